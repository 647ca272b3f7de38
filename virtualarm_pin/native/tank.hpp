// The energy tank (law/tank.py's Tank): T paid from every rise of H and filled by every fall, up
// to its cap; the pace sigma = min(1, T / (RESERVE T_max)) of the moving targets' clock.
#pragma once

#include <algorithm>
#include <cmath>

namespace virtualarm {

constexpr double TANK_RESERVE = 0.1;  // law/tank.py's RESERVE

struct TankSpec {
  double initial = 0, cap = 0;  // T(0), T_max [J]; a cap of 0: no tank
};

class Tank {
 public:
  Tank() = default;
  explicit Tank(const TankSpec &spec) : spec_(spec) { reset(); }
  bool on() const { return spec_.cap > 0; }
  void reset() {
    level_ = lowest_ = spec_.initial;
    steps_ = lowest_step_ = 0;
    last_ = NAN;
    pace_ = pace_of(level_);
  }
  // The next step's H [J]: its rise paid from T, its fall back into T (up to the cap).
  void account(double H) {
    if (!std::isnan(last_)) {
      ++steps_;
      level_ = std::min(spec_.cap, level_ - (H - last_));
      if (level_ < lowest_) lowest_ = level_, lowest_step_ = steps_;
    }
    last_ = H;
    pace_ = pace_of(level_);
  }
  double level() const { return level_; }
  double lowest() const { return lowest_; }
  long lowest_step() const { return lowest_step_; }
  double pace() const { return pace_; }

 private:
  double pace_of(double level) const {
    const double reserve = TANK_RESERVE * spec_.cap;
    return reserve > 0 ? std::clamp(level / reserve, 0.0, 1.0) : 1.0;
  }
  TankSpec spec_;
  double level_ = 0, lowest_ = 0, last_ = NAN, pace_ = 1;
  long steps_ = 0, lowest_step_ = 0;
};

}  // namespace virtualarm
