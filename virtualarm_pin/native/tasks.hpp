// Tasks (law/tasks.py): each adds its world wrench (force at the world origin, moment about it) to
// its carrier joint; summed from the tip down and dotted with the joint Jacobian, the wrenches
// give sum_t J_t^T W_t e_t, eq. (10), for every arm at once.
#pragma once

#include <map>
#include <memory>
#include <string>

#include "paths.hpp"
#include "term.hpp"

namespace virtualarm {

struct TaskSpec {
  std::string kind = "point";  // its kind's name (law/tasks.py's Task.kind; kinds.hpp's TASKS)
  int arm = 0;  // the arm whose spring it is (E_arms, X_target)
  PointSpec point;
  Vector3d target = Vector3d::Zero();  // [m], world
  Matrix3d target_rotation = Matrix3d::Identity();  // R*, world (orientation tasks)
  VectorXd weight;                     // W, one per controlled axis [N/m or N m/rad]
  PathSpec path;                       // a moving target (fixed: target / target_rotation)
  PointSpec other;                     // relative tasks: the other arm's frame (b)
  Vector3d offset = Vector3d::Zero();  // relative tasks: d in b's frame [m]
  std::map<std::string, Vector3d> vectors;  // a kind's own named vectors (a plane's normal, ...)
  // One of its own vectors, by name (refused by name where the spec lacks it).
  const Vector3d &vector(const std::string &name) const {
    const auto found = vectors.find(name);
    if (found == vectors.end()) throw std::invalid_argument(kind + " task: its spec has no vector " + name);
    return found->second;
  }
};

// What every task kind of this header shares: its arm, its point's carrier, its axes, its path.
class AxisTask : public Task {
 public:
  explicit AxisTask(const TaskSpec &spec)
      : spec_(spec), arm_(spec.arm), carrier_(spec.point.carrier), path_(spec.path), axes_(spec.point.axes) {}
  void check(const Model &model, int arms) const override {
    if (carrier_ < 1 || carrier_ >= model.njoints) throw std::invalid_argument("carrier joint out of range");
    for (const int a : axes_)
      if (a < 0 || a > 2) throw std::invalid_argument("axis out of range");
    if (arm_ < 0 || arm_ >= arms) throw std::invalid_argument("task of an arm out of range");
  }
  int arm() const override { return arm_; }
  int size() const override { return static_cast<int>(axes_.size()); }
  bool moving() const override { return !path_.fixed(); }
  void weights(VectorXd &w, int row) const override { w.segment(row, size()) = spec_.weight; }

 protected:
  // Its target's acceleration at t (zero for a fixed target).
  Vector3d target_acceleration(double t) const { return path_.fixed() ? Vector3d::Zero() : path_.acceleration(t); }
  // Its weights scattered onto the world axes it controls (zero on the others) [N/m or N m/rad].
  static Vector3d axis_weights(const TaskSpec &spec, const char *what) {
    if (spec.weight.size() != static_cast<long>(spec.point.axes.size()))
      throw std::invalid_argument(std::string(what) + " needs one weight per axis");
    Vector3d weight = Vector3d::Zero();
    for (size_t a = 0; a < spec.point.axes.size(); ++a) weight[spec.point.axes[a]] = spec.weight[a];
    return weight;
  }
  // Whether its target's record is to be written (a moving target: always; a fixed one: once).
  bool record_target() {
    if (!stale_ && path_.fixed()) return false;
    stale_ = false;
    return true;
  }
  TaskSpec spec_;  // as built (reset)
  bool stale_ = true;
  const int arm_, carrier_;
  TargetPath path_;
  std::vector<int> axes_;
};

class PointTask : public AxisTask {  // e = X* - X over the controlled axes
 public:
  static inline const std::vector<FieldSpec> FIELDS = {{"X_target", 3}};

  PointTask(const TaskSpec &spec, Outputs &outputs)
      : AxisTask(spec), target_(spec.target), weight_(axis_weights(spec, "a point task")), slot_(outputs.index("X_target")) {}
  Vector3d target_at(double t) const {
    if (path_.fixed()) return target_;
    Vector3d x, rate;
    path_.position(t, x, rate);
    return x;
  }
  void apply(const State &state, Forces &forces, Outputs &outputs) override {
    const Vector3d p = state.positions.row(arm_).transpose();
    const Vector3d target = target_at(state.t);
    const Vector3d error = target - p;
    const Vector3d f = weight_.cwiseProduct(error);  // zero on uncontrolled axes
    forces.wrench.row(carrier_).head<3>() += f.transpose();
    forces.wrench.row(carrier_).tail<3>() += p.cross(f).transpose();
    forces.arm_energy[arm_] += 0.5 * error.dot(f);
    if (record_target()) Eigen::Map<Vector3d>(outputs.row(slot_, arm_)) = target;
  }
  void rows(const State &state, MatrixXd &J, VectorXd &r, int row) const override {
    const MatrixXd full = point_jacobian(state.model, state.data, carrier_, state.positions.row(arm_).transpose());
    Vector3d x, rate = Vector3d::Zero();
    if (!path_.fixed()) path_.position(state.t, x, rate);
    for (int a = 0; a < size(); ++a) J.row(row + a) = full.row(axes_[a]), r[row + a] = rate[axes_[a]];
  }
  void accelerations(const State &state, const Data &motion, double scale, VectorXd &out, int row) const override {
    const Vector3d a = scale * target_acceleration(state.t) - point_acceleration(motion, carrier_, spec_.point.local).first;
    for (int k = 0; k < size(); ++k) out[row + k] = a[axes_[k]];
  }
  void set_target(const Vector3d &target) override {
    target_ = target, path_ = TargetPath(PathSpec()), stale_ = true;
  }
  // New weights W [N/m], one per controlled axis (the step API's set_stiffness).
  void set_weight(const VectorXd &weight) override {
    spec_.weight = weight;
    weight_ = axis_weights(spec_, "a point task");
  }
  void reset() override {
    target_ = spec_.target, path_ = TargetPath(spec_.path), stale_ = true;
    spec_.weight = given_weight_, weight_ = axis_weights(spec_, "a point task");
  }

 private:
  VectorXd given_weight_ = spec_.weight;  // the spec's, that reset() puts back
  Vector3d target_, weight_;
  int slot_;
};

// E_rot = 1/2 phi^T K phi, phi = log3(R R*^T) over the controlled world axes (tasks.OrientationTask):
// the generalized force -J_omega^T Jlog3 K phi is that of the pure moment m = -Jlog3 K phi.
class OrientationTask : public AxisTask {
 public:
  static inline const std::vector<FieldSpec> FIELDS = {{"R_err", 1}, {"R_target", 4}};

  OrientationTask(const TaskSpec &spec, Outputs &outputs)
      : AxisTask(spec),
        local_(spec.point.rotation),
        target_(spec.target_rotation),
        weight_(axis_weights(spec, "an orientation task")),
        error_slot_(outputs.index("R_err")),
        target_slot_(outputs.index("R_target")) {}
  Matrix3d target_at(double t, Vector3d *omega = nullptr) const {
    if (path_.fixed()) {
      if (omega) omega->setZero();
      return target_;
    }
    Matrix3d R;
    Vector3d w;
    path_.rotation(t, R, w);
    if (omega) *omega = w;
    return R;
  }
  void apply(const State &state, Forces &forces, Outputs &outputs) override {
    const Matrix3d target = target_at(state.t);
    const Matrix3d difference = state.data.oMi[carrier_].rotation() * local_ * target.transpose();
    double angle;
    const Vector3d phi = pinocchio::log3(difference, angle);
    Matrix3d jlog;
    pinocchio::Jlog3(angle, phi, jlog);
    const Vector3d k_phi = weight_.cwiseProduct(phi);
    forces.wrench.row(carrier_).tail<3>() -= (jlog * k_phi).transpose();
    forces.arm_energy[arm_] += 0.5 * phi.dot(k_phi);
    *outputs.row(error_slot_, arm_) = angle;
    if (record_target()) {
      const Eigen::Quaterniond quat(target);
      double *q = outputs.row(target_slot_, arm_);
      q[0] = quat.x(), q[1] = quat.y(), q[2] = quat.z(), q[3] = quat.w();
    }
  }
  void rows(const State &state, MatrixXd &J, VectorXd &r, int row) const override {  // J = Jlog3^T J_omega, r = Jlog3 omega*
    Vector3d omega;
    const Matrix3d difference = state.data.oMi[carrier_].rotation() * local_ * target_at(state.t, &omega).transpose();
    double angle;
    const Vector3d phi = pinocchio::log3(difference, angle);
    Matrix3d jlog;
    pinocchio::Jlog3(angle, phi, jlog);
    const MatrixXd angular =
        point_jacobian(state.model, state.data, carrier_, state.positions.row(arm_).transpose()).bottomRows(3);
    const MatrixXd full = jlog.transpose() * angular;
    const Vector3d rate = jlog * omega;
    for (int a = 0; a < size(); ++a) J.row(row + a) = full.row(axes_[a]), r[row + a] = rate[axes_[a]];
  }
  // Jlog3 d omega*/dt (times scale) less Jlog3^T times the frame's drift (the rate of Jlog3 left out).
  void accelerations(const State &state, const Data &motion, double scale, VectorXd &out, int row) const override {
    const Matrix3d difference = state.data.oMi[carrier_].rotation() * local_ * target_at(state.t).transpose();
    double angle;
    const Vector3d phi = pinocchio::log3(difference, angle);
    Matrix3d jlog;
    pinocchio::Jlog3(angle, phi, jlog);
    const Vector3d drift = point_acceleration(motion, carrier_, spec_.point.local).second;
    const Vector3d a = jlog * (scale * target_acceleration(state.t)) - jlog.transpose() * drift;
    for (int k = 0; k < size(); ++k) out[row + k] = a[axes_[k]];
  }
  void set_rotation(const Matrix3d &target) override {
    target_ = target, path_ = TargetPath(PathSpec()), stale_ = true;
  }
  void reset() override { target_ = spec_.target_rotation, path_ = TargetPath(spec_.path), stale_ = true; }

 private:
  Matrix3d local_, target_;
  Vector3d weight_;
  int error_slot_, target_slot_;
};

// e = (X_b + R_b d) - X_a (tasks.RelativeTask): the force W e pulls a toward b' = X_b + R_b d and b'
// toward a, one world wrench on each carrier; its target b' is recorded as X_target. A target set
// live makes it a point task on that target (the arm leaves the relation).
class RelativeTask : public AxisTask {
 public:
  RelativeTask(const TaskSpec &spec, Outputs &outputs)
      : AxisTask(spec), weight_(axis_weights(spec, "a relative task")), slot_(outputs.index("X_target")) {}
  void check(const Model &model, int arms) const override {
    AxisTask::check(model, arms);
    if (spec_.other.carrier < 1 || spec_.other.carrier >= model.njoints)
      throw std::invalid_argument("relative task: the other carrier joint is out of range");
  }
  Vector3d anchor(const Data &data) const {  // b', world
    return data.oMi[spec_.other.carrier].act(Vector3d(spec_.other.local + spec_.other.rotation * spec_.offset));
  }
  Vector3d target(const State &state) const { return fixed_ ? target_ : anchor(state.data); }
  void apply(const State &state, Forces &forces, Outputs &outputs) override {
    const Vector3d p = state.positions.row(arm_).transpose(), goal = target(state);
    const Vector3d f = weight_.cwiseProduct(goal - p);  // zero on uncontrolled axes
    forces.wrench.row(carrier_).head<3>() += f.transpose();
    forces.wrench.row(carrier_).tail<3>() += p.cross(f).transpose();
    if (!fixed_) {
      forces.wrench.row(spec_.other.carrier).head<3>() -= f.transpose();
      forces.wrench.row(spec_.other.carrier).tail<3>() -= goal.cross(f).transpose();
    }
    forces.arm_energy[arm_] += 0.5 * (goal - p).dot(f);
    Eigen::Map<Vector3d>(outputs.row(slot_, arm_)) = goal;
  }
  void rows(const State &state, MatrixXd &J, VectorXd &r, int row) const override {  // J_a - J_b', r = 0
    MatrixXd full = point_jacobian(state.model, state.data, carrier_, state.positions.row(arm_).transpose());
    if (!fixed_) full -= point_jacobian(state.model, state.data, spec_.other.carrier, anchor(state.data));
    for (int a = 0; a < size(); ++a) J.row(row + a) = full.row(axes_[a]), r[row + a] = 0;
  }
  void accelerations(const State &state, const Data &motion, double, VectorXd &out, int row) const override {
    Vector3d a = -point_acceleration(motion, carrier_, spec_.point.local).first;
    if (!fixed_) {
      const Vector3d local = spec_.other.local + spec_.other.rotation * spec_.offset;
      a += point_acceleration(motion, spec_.other.carrier, local).first;
    }
    for (int k = 0; k < size(); ++k) out[row + k] = a[axes_[k]];
  }
  void set_target(const Vector3d &target) override { target_ = target, fixed_ = true; }
  void reset() override { fixed_ = false; }

 private:
  Vector3d weight_, target_ = Vector3d::Zero();
  bool fixed_ = false;
  int slot_;
};

}  // namespace virtualarm
