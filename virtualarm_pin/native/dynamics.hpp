// The hand-written dynamics passes of the law (law/subsystem.py's g(theta) and the reference
// motion's Coriolis term): one pass each way over the placements computeJointJacobians already
// left in the loop's data, no joint recomputed (every compiled joint has one DoF and a constant
// motion subspace, chain.hpp's make_joint).
#pragma once

#include <pinocchio/algorithm/kinematics.hpp>

#include "chain.hpp"

namespace virtualarm {

class Dynamics {
 public:
  Dynamics() = default;
  explicit Dynamics(const Model &model) : motion_(model) {
    coriolis_ = gravity_ = VectorXd::Zero(model.nv);
    motion_.v[0].setZero(), motion_.a[0].setZero();
    lift_.assign(model.njoints, pinocchio::Motion::Zero());
    lift_[0].linear(-model.gravity.linear());  // the base accelerates against gravity
    weight_.assign(model.njoints, pinocchio::Force::Zero());
    axes_.assign(model.njoints, pinocchio::Motion::Zero());  // each joint's motion subspace S_j
    pinocchio::forwardKinematics(model, motion_, pinocchio::neutral(model));
    for (int j = 1; j < model.njoints; ++j)
      axes_[j] = pinocchio::Motion(Eigen::Matrix<double, 6, 1>(motion_.joints[j].S().matrix().col(0)));
  }

  // g(theta): Pinocchio's computeGeneralizedGravity, rnea(q, 0, 0), over the placements in `data`.
  const VectorXd &gravity(const Model &model, const Data &data) {
    for (int j = 1; j < model.njoints; ++j) {  // the bodies' accelerations against gravity
      lift_[j] = data.liMi[j].actInv(lift_[model.parents[j]]);
      weight_[j] = model.inertias[j] * lift_[j];
    }
    for (int j = model.njoints - 1; j >= 1; --j) {
      gravity_[model.idx_vs[j]] = axes_[j].toVector().dot(weight_[j].toVector());
      if (model.parents[j] > 0) weight_[model.parents[j]] += data.liMi[j].act(weight_[j]);
    }
    return gravity_;
  }
  // g(theta) of the last gravity() call.
  const VectorXd &last_gravity() const { return gravity_; }

  // C(theta, v) v of the reference motion v = theta_dot*, and in motion() its kinematics with
  // theta_ddot = 0 (the bodies' velocities and drift accelerations, without gravity): rnea(q, v, 0) - g(q).
  const VectorXd &reference_motion(const Model &model, const Data &data, const VectorXd &v) {
    for (int j = 1; j < model.njoints; ++j) {  // the forward pass (rnea's, with theta_ddot = 0, no gravity)
      const int parent = model.parents[j];
      const pinocchio::SE3 &X = data.liMi[j];
      const pinocchio::Motion joint = axes_[j] * v[model.idx_vs[j]];
      motion_.v[j] = X.actInv(motion_.v[parent]) + joint;
      motion_.a[j] = X.actInv(motion_.a[parent]) + motion_.v[j].cross(joint);
      motion_.oMi[j] = data.oMi[j];
      const pinocchio::Inertia &inertia = model.inertias[j];
      motion_.f[j] = inertia * motion_.a[j] + motion_.v[j].cross(inertia * motion_.v[j]);
    }
    for (int j = model.njoints - 1; j >= 1; --j) {  // the backward pass
      coriolis_[model.idx_vs[j]] = axes_[j].toVector().dot(motion_.f[j].toVector());
      if (model.parents[j] > 0) motion_.f[model.parents[j]] += data.liMi[j].act(motion_.f[j]);
    }
    return coriolis_;
  }
  // The reference motion's kinematics of the last reference_motion() call.
  const Data &motion() const { return motion_; }

 private:
  Data motion_;
  VectorXd coriolis_, gravity_;
  std::vector<pinocchio::Motion> axes_;   // S_j of each joint
  std::vector<pinocchio::Motion> lift_;   // the bodies' accelerations of gravity() (base: -g)
  std::vector<pinocchio::Force> weight_;  // and the forces they take
};

}  // namespace virtualarm
