// The energy tank (law/tank.py's Tank): T paid from every rise of H and filled by every fall, up
// to its cap; the pace sigma = min(1, T / (RESERVE T_max)) of the moving targets' clock.
#pragma once

#include <algorithm>
#include <cmath>

namespace virtualarm {

constexpr double TANK_RESERVE = 0.1;  // law/tank.py's RESERVE, LEAD, FADE
constexpr double TANK_LEAD = 4.0;
constexpr double TANK_FADE = 0.99;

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
    last_ = NAN, injection_ = 0;
    pace_ = used_ = pace_of(level_);
  }
  // The next step's H [J]: its rise paid from T, its fall back into T (up to the cap); the pace,
  // T over the reserve: the larger of its part of the cap and LEAD steps of what a step at full
  // pace puts in, as measured (law/tank.py's Tank.account).
  void account(double H) {
    if (!std::isnan(last_)) {
      ++steps_;
      const double rise = H - last_;
      level_ = std::min(spec_.cap, level_ - rise);
      if (level_ < lowest_) lowest_ = level_, lowest_step_ = steps_;
      const double per_pace = rise > 0 && used_ > 0 ? rise / used_ : 0.0;
      injection_ = std::max(per_pace, TANK_FADE * injection_);
    }
    last_ = H;
    used_ = pace_, pace_ = pace_of(level_);
  }
  double level() const { return level_; }
  double lowest() const { return lowest_; }
  long lowest_step() const { return lowest_step_; }
  double pace() const { return pace_; }

 private:
  double pace_of(double level) const {
    const double reserve = std::max(TANK_RESERVE * spec_.cap, TANK_LEAD * injection_);
    return reserve > 0 ? std::clamp(level / reserve, 0.0, 1.0) : 1.0;
  }
  TankSpec spec_;
  double level_ = 0, lowest_ = 0, last_ = NAN, pace_ = 1, used_ = 1;  // used_: the pace of the step that ran
  double injection_ = 0;  // what a step at full pace puts in, lately [J]
  long steps_ = 0, lowest_step_ = 0;
};

}  // namespace virtualarm
