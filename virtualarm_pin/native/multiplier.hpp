// The multiplier lambda (law/multiplier.py), eqs. (17)-(19).
#pragma once

#include "chain.hpp"

namespace virtualarm {

struct MultiplierSpec {  // eqs. (17)-(19)
  double gmax = 50, s0 = 0.1, alpha = 1e-7;
  bool alpha_times_gprime = true;
};


class Multiplier {
 public:
  explicit Multiplier(const MultiplierSpec &spec) : spec_(spec) {}
  double s0() const { return spec_.s0; }
  // lambda = g(s), eq. (18), written so that no exponential overflows.
  double value(double s) const {
    if (s >= 0) return spec_.gmax / (1.0 + std::exp(-s));
    const double e = std::exp(s);
    return spec_.gmax * e / (1.0 + e);
  }
  // g'(s) = gmax e^-|s| / (1 + e^-|s|)^2 (= lambda (1 - lambda/gmax) without its cancellation).
  double slope(double s) const {
    const double e = std::exp(-std::abs(s));
    return spec_.gmax * e / ((1.0 + e) * (1.0 + e));
  }
  // ds/dt, eq. (19); s stops where g'(s) has underflowed.
  double rate(double s, double delta_norm, double q_value) const {
    if (spec_.alpha_times_gprime) return -spec_.alpha * delta_norm / q_value;
    const double g = slope(s);
    if (g <= 1e-300) return 0.0;
    return -spec_.alpha * delta_norm / (q_value * g);
  }

 private:
  MultiplierSpec spec_;
};

}  // namespace virtualarm
