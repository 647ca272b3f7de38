// The velocity brake (law/brake.py): implicit damping at the next velocity, on the joints a
// semi-implicit Euler step would take past their velocity limits, only against their motion.
#pragma once

#include <pinocchio/algorithm/aba.hpp>

#include <algorithm>
#include <cmath>

#include "chain.hpp"

namespace virtualarm {

constexpr int BRAKE_SWEEPS = 200;         // brake.SWEEPS
constexpr double BRAKE_TOLERANCE = 1e-9;  // brake.TOLERANCE

// brake.brake_forces: f with v+ = free - response f within +-limit, f_j v+_j >= 0 (projected
// Gauss-Seidel on the complementarity problem; response = dt M^-1).
inline VectorXd brake_forces(const VectorXd &free, const VectorXd &limit, const MatrixXd &response) {
  const int nv = static_cast<int>(free.size());
  VectorXd force = VectorXd::Zero(nv), after = free;
  for (int sweep = 0; sweep < BRAKE_SWEEPS; ++sweep) {
    double moved = 0;
    for (int j = 0; j < nv; ++j) {
      if (!(std::abs(after[j]) > limit[j]) && force[j] == 0) continue;
      const double d = response(j, j);
      const double unbraked = after[j] + d * force[j];  // joint j's next velocity without its own brake
      const double brake = (unbraked - std::clamp(unbraked, -limit[j], limit[j])) / d;
      const double change = brake - force[j];
      if (change == 0) continue;
      force[j] = brake;
      after.noalias() -= response.col(j) * change;
      moved = std::max(moved, std::abs(change) * d / limit[j]);
    }
    if (moved < BRAKE_TOLERANCE) break;
  }
  return force;
}

class VelocityBrake {
 public:
  VelocityBrake() = default;
  VelocityBrake(const Model &model, const VectorXd &limit, bool on) : data_(model), limit_(limit), on_(on) {}
  bool on() const { return on_; }
  // The brake's force for a step of dt from (q, v) whose acceleration without it is `accel`:
  // subtracted from the motors' torque, and M^-1 force from accel; false where nothing brakes.
  bool apply(const Model &model, const VectorXd &q, const VectorXd &v, double dt, VectorXd &accel,
             VectorXd &force) {
    const VectorXd free = v + dt * accel;
    if (!((free.array().abs() > limit_.array()).any())) return false;
    pinocchio::computeMinverse(model, data_, q);
    data_.Minv.triangularView<Eigen::StrictlyLower>() = data_.Minv.transpose().triangularView<Eigen::StrictlyLower>();
    force = brake_forces(free, limit_, dt * data_.Minv);
    accel.noalias() -= data_.Minv * force;
    return true;
  }
  // The acceleration without the brake at (q, v) under the motors' torque (the step API's: its
  // plant integrates outside).
  VectorXd free_accel(const Model &model, const VectorXd &q, const VectorXd &v, const VectorXd &motor) {
    return pinocchio::aba(model, data_, q, v, motor);
  }

 private:
  Data data_;
  VectorXd limit_;
  bool on_ = false;
};

}  // namespace virtualarm
