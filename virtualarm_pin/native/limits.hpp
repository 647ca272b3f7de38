// Limits (law/limits.py): the joint-limit barrier U and the actuators' torque clamp.
#pragma once

#include <memory>

#include "term.hpp"

namespace virtualarm {

struct JointLimitsSpec {  // limits.py: the joint-limit barrier U (no joints: off)
  std::vector<int> q_index, v_index;  // each limited joint's place in q and v
  VectorXd lower, upper;              // [rad or m]
  double margin = 0.1, stiffness = 100;  // d [rad or m], k [N m/rad or N/m]
  double share = 1;                      // the arms' summed shares of it (a node: its own)
  VectorXd inertia;                      // m_j = 1/(M^-1)_jj at the start posture, every joint [kg m^2 or kg]
  double braking = 0;                    // b: the drag toward a limit in the band [-]
};

struct ClampSpec {  // limits.py: the actuators' torque clamp
  VectorXd effort;  // |tau_j| <= effort_j [N m or N] (empty: no effort clamp; inf: that joint none)
  double rate = 0;  // |d tau_j / dt| <= rate [N m/s] (0: no rate limit)
};


constexpr double CONTINUATION = 0.1;  // x_c = d / 10: below it U continues by its Taylor polynomial
constexpr double SPEED_TIME = 5e-3;   // T [s]: the braking toward a limit has its rate capped at 1/T

// limits.band_profile: k/2 d^2 (d/x - 1)^2 for x < d, 0 beyond, its slope; returns false beyond d.
bool band_profile(double x, double d, double k, double &value, double &slope) {
  if (x >= d) return false;
  const double xc = CONTINUATION * d, rc = 1.0 / CONTINUATION, r = d / std::max(x, xc);
  value = 0.5 * k * d * d * (r - 1) * (r - 1), slope = -k * d * r * r * (r - 1);
  if (x < xc) {  // second-order Taylor continuation at x_c
    const double curvature = k * rc * rc * rc * (3 * rc - 2), h = x - xc;
    value += slope * h + 0.5 * curvature * h * h;
    slope += curvature * h;
  }
  return true;
}

// The arms' shares of the joint-limit barrier (law/limits.py's LimitShare), all at once:
// -share dU/dtheta, energy share U.
class JointLimits : public Term {
 public:
  JointLimits(const JointLimitsSpec &spec, int nv) : spec_(spec), gradient_(nv) {
    const size_t n = spec.q_index.size();
    if (spec.v_index.size() != n || static_cast<size_t>(spec.lower.size()) != n ||
        static_cast<size_t>(spec.upper.size()) != n)
      throw std::invalid_argument("barrier: q_index, v_index, lower and upper differ in length");
    if (on() && spec.inertia.size() != nv) throw std::invalid_argument("barrier: inertia does not match the chain");
  }
  bool on() const { return !spec_.q_index.empty(); }
  void check(const Model &model, int) const override {
    for (size_t i = 0; i < spec_.q_index.size(); ++i)
      if (spec_.q_index[i] < 0 || spec_.q_index[i] >= model.nq || spec_.v_index[i] < 0 || spec_.v_index[i] >= model.nv)
        throw std::invalid_argument("barrier joint out of range");
  }
  void apply(const State &state, Forces &forces, Outputs &) override {  // each arm's share -(1/n) dU/dtheta, summed
    gradient_.setZero();
    const double share = spec_.share * scale_;
    forces.U += share * evaluate(state.q, gradient_);
    drag(state.q, state.v, gradient_);
    forces.joint -= share * gradient_;
  }
  bool spread() const override { return true; }
  void set_scale(double scale) override { scale_ = scale; }
  // U_j = k/2 d^2 (d/x - 1)^2 for x < d (x: distance to the nearer limit), 0 beyond; adds dU/dtheta.
  double evaluate(const VectorXd &q, VectorXd &gradient) const {
    double U = 0, value, slope;
    for (size_t i = 0; i < spec_.q_index.size(); ++i) {
      const double theta = q[spec_.q_index[i]], below = theta - spec_.lower[i], above = spec_.upper[i] - theta;
      const bool lower_side = below <= above;
      if (!band_profile(lower_side ? below : above, spec_.margin, spec_.stiffness, value, slope)) continue;
      U += value;
      gradient[spec_.v_index[i]] += lower_side ? slope : -slope;
    }
    return U;
  }
  // Subtracts the drag toward a limit in the band (limits.JointLimitBarrier.drag):
  // -m_j min(b |v_j| / d, 1/T) v_j s(x).
  void drag(const VectorXd &q, const VectorXd &v, VectorXd &gradient) const {
    if (spec_.braking > 0)
      for (size_t i = 0; i < spec_.q_index.size(); ++i) {
        const int iv = spec_.v_index[i];
        const double theta = q[spec_.q_index[i]], below = theta - spec_.lower[i], above = spec_.upper[i] - theta;
        const bool lower_side = below <= above;
        if (!(lower_side ? v[iv] < 0 : v[iv] > 0)) continue;
        const double u = std::clamp(2.0 * (1.0 - (lower_side ? below : above) / spec_.margin), 0.0, 1.0);
        const double rate = std::min(spec_.braking * std::abs(v[iv]) / spec_.margin, 1.0 / SPEED_TIME);
        gradient[iv] += spec_.inertia[iv] * rate * v[iv] * (u * u * (3 - 2 * u));
      }
  }

 private:
  JointLimitsSpec spec_;
  VectorXd gradient_;
  double scale_ = 1;
};


// What virtualarm_pin.native fills in for the limits' terms (LoopSpec has it), and the terms it makes.
struct LimitSpecs {
  JointLimitsSpec joint_limits;  // the arms' share of the joint limits' U (no joints: off)
};
inline const std::vector<const std::vector<FieldSpec> *> LIMIT_FIELDS = {};  // they record none
inline void make_limit_terms(const LimitSpecs &spec, int nv, Outputs &, std::vector<std::unique_ptr<Term>> &terms) {
  auto limits = std::make_unique<JointLimits>(spec.joint_limits, nv);
  if (limits->on()) terms.push_back(std::move(limits));
}

// |tau_j| <= effort_j and |tau_j - tau_j(previous step)| <= rate dt; counts the steps each acted on.
class Clamp {
 public:
  Clamp(const ClampSpec &spec, int nv) : spec_(spec), effort_steps_(nv, 0), rate_steps_(nv, 0) {
    if (spec.effort.size() != 0 && spec.effort.size() != nv) throw std::invalid_argument("effort has the wrong size");
  }
  bool on() const { return spec_.effort.size() != 0 || spec_.rate > 0; }
  void reset() {
    has_previous_ = has_reference_ = false;
    std::fill(effort_steps_.begin(), effort_steps_.end(), 0);
    std::fill(rate_steps_.begin(), rate_steps_.end(), 0);
    rate_work_ = 0;
  }
  // The torque the actuators give for the law's tau at a step of dt [s]; a new step moves the
  // reference of the rate limit, the stages of a step are clamped about their step's reference.
  // `motor` (the plant's gravity, where it adds it): the clamps act on tau + motor, what the
  // motors give. A new step with `v` adds the rate clamp's work (clamped - tau) . v dt [J].
  void apply(VectorXd &tau, double dt, bool new_step, const VectorXd *v = nullptr, const VectorXd *motor = nullptr) {
    if (new_step) reference_ = previous_, has_reference_ = has_previous_;
    if (motor != nullptr) tau += *motor;
    for (int j = 0; j < tau.size(); ++j) {
      double value = tau[j];
      if (spec_.rate > 0 && has_reference_) {
        const double band = spec_.rate * dt;
        const double clipped = std::clamp(value, reference_[j] - band, reference_[j] + band);
        if (new_step && clipped != value) {
          ++rate_steps_[j];
          if (v != nullptr) rate_work_ += (clipped - value) * (*v)[j] * dt;
        }
        value = clipped;
      }
      if (spec_.effort.size() != 0) {
        const double clipped = std::clamp(value, -spec_.effort[j], spec_.effort[j]);
        if (new_step && clipped != value) ++effort_steps_[j];
        value = clipped;
      }
      tau[j] = value;
    }
    if (new_step) previous_ = tau, has_previous_ = true;
    if (motor != nullptr) tau -= *motor;
  }
  // The energy the rate clamp has fed into the loop since the reset [J] (limits.TorqueLimiter).
  double rate_work() const { return rate_work_; }
  std::pair<std::vector<long>, std::vector<long>> counts() const { return {effort_steps_, rate_steps_}; }

 private:
  ClampSpec spec_;
  VectorXd previous_, reference_;
  bool has_previous_ = false, has_reference_ = false;
  std::vector<long> effort_steps_, rate_steps_;
  double rate_work_ = 0;
};

}  // namespace virtualarm
