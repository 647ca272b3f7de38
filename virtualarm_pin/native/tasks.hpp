// Tasks (law/tasks.py): each adds its world wrench (force at the world origin, moment about it) to
// its carrier joint; summed from the tip down and dotted with the joint Jacobian, the wrenches
// give sum_t J_t^T W_t e_t, eq. (10), for every arm at once.
#pragma once

#include "paths.hpp"

namespace virtualarm {

enum class TaskKind { point, orientation };  // law/tasks.py's TASKS

struct TaskSpec {
  TaskKind kind = TaskKind::point;
  int arm = 0;  // the arm whose spring it is (E_arms, X_target)
  PointSpec point;
  Vector3d target = Vector3d::Zero();  // [m], world
  Matrix3d target_rotation = Matrix3d::Identity();  // R*, world (orientation tasks)
  VectorXd weight;                     // W, one per controlled axis [N/m or N m/rad]
  PathSpec path;                       // a moving target (fixed: target / target_rotation)
};


class Task {
 public:
  explicit Task(const TaskSpec &spec)
      : arm(spec.arm), carrier(spec.point.carrier), path_(spec.path), axes_(spec.point.axes) {}
  virtual ~Task() = default;
  // Add this task's wrench at time t [s] to wrench.row(carrier); return its energy 1/2 e^T W e
  // [J]. An orientation task also writes its arm's rotation error |phi| [rad] into R_err.
  virtual double apply(const Data &data, const RowsX3 &positions, Wrenches &wrench, VectorXd &R_err,
                       double t) const = 0;
  // What the record shows of the target at t (X_target, or R_target as a quaternion x y z w).
  virtual void target(RowsX3 &X_target, Rows4 &R_target, double t) const = 0;
  // Its Jacobian rows J = -de/dtheta and the target's rate r (de/dt = r - J theta_dot) at t,
  // from row `row` of J and r on (the feedforward of moving targets).
  virtual void rows(const Model &model, const Data &data, const RowsX3 &positions, double t, MatrixXd &J,
                    VectorXd &r, int row) const = 0;
  // A new fixed position or rotation target (the step API's set_target); others ignore it.
  virtual void set_target(const Vector3d &) {}
  virtual void set_rotation(const Matrix3d &) {}
  bool moving() const { return !path_.fixed(); }
  int size() const { return static_cast<int>(axes_.size()); }
  const int arm, carrier;

 protected:
  TargetPath path_;
  std::vector<int> axes_;
};

class PointTask : public Task {  // e = X* - X over the controlled axes
 public:
  explicit PointTask(const TaskSpec &spec) : Task(spec), target_(spec.target), weight_(Vector3d::Zero()) {
    if (spec.weight.size() != static_cast<long>(spec.point.axes.size()))
      throw std::invalid_argument("a point task needs one weight per axis");
    for (size_t a = 0; a < spec.point.axes.size(); ++a) weight_[spec.point.axes[a]] = spec.weight[a];
  }
  Vector3d target_at(double t) const {
    if (path_.fixed()) return target_;
    Vector3d x, rate;
    path_.position(t, x, rate);
    return x;
  }
  double apply(const Data &, const RowsX3 &positions, Wrenches &wrench, VectorXd &, double t) const override {
    const Vector3d p = positions.row(arm).transpose();
    const Vector3d error = target_at(t) - p;
    const Vector3d f = weight_.cwiseProduct(error);  // zero on uncontrolled axes
    wrench.row(carrier).head<3>() += f.transpose();
    wrench.row(carrier).tail<3>() += p.cross(f).transpose();
    return 0.5 * error.dot(f);
  }
  void target(RowsX3 &X_target, Rows4 &, double t) const override { X_target.row(arm) = target_at(t).transpose(); }
  void rows(const Model &model, const Data &data, const RowsX3 &positions, double t, MatrixXd &J, VectorXd &r,
            int row) const override {
    const MatrixXd full = point_jacobian(model, data, carrier, positions.row(arm).transpose());
    Vector3d x, rate = Vector3d::Zero();
    if (!path_.fixed()) path_.position(t, x, rate);
    for (int a = 0; a < size(); ++a) J.row(row + a) = full.row(axes_[a]), r[row + a] = rate[axes_[a]];
  }
  void set_target(const Vector3d &target) override { target_ = target, path_ = TargetPath(PathSpec()); }

 private:
  Vector3d target_, weight_;
};

// E_rot = 1/2 phi^T K phi, phi = log3(R R*^T) over the controlled world axes (tasks.OrientationTask):
// the generalized force -J_omega^T Jlog3 K phi is that of the pure moment m = -Jlog3 K phi.
class OrientationTask : public Task {
 public:
  explicit OrientationTask(const TaskSpec &spec)
      : Task(spec), local_(spec.point.rotation), target_(spec.target_rotation), weight_(Vector3d::Zero()) {
    if (spec.weight.size() != static_cast<long>(spec.point.axes.size()))
      throw std::invalid_argument("an orientation task needs one weight per rotation axis");
    for (size_t a = 0; a < spec.point.axes.size(); ++a) weight_[spec.point.axes[a]] = spec.weight[a];
  }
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
  double apply(const Data &data, const RowsX3 &, Wrenches &wrench, VectorXd &R_err, double t) const override {
    const Matrix3d difference = data.oMi[carrier].rotation() * local_ * target_at(t).transpose();
    double angle;
    const Vector3d phi = pinocchio::log3(difference, angle);
    Matrix3d jlog;
    pinocchio::Jlog3(angle, phi, jlog);
    const Vector3d k_phi = weight_.cwiseProduct(phi);
    wrench.row(carrier).tail<3>() -= (jlog * k_phi).transpose();
    R_err[arm] = angle;
    return 0.5 * phi.dot(k_phi);
  }
  void rows(const Model &model, const Data &data, const RowsX3 &positions, double t, MatrixXd &J, VectorXd &r,
            int row) const override {  // J = Jlog3^T J_omega, r = Jlog3 omega*
    Vector3d omega;
    const Matrix3d difference = data.oMi[carrier].rotation() * local_ * target_at(t, &omega).transpose();
    double angle;
    const Vector3d phi = pinocchio::log3(difference, angle);
    Matrix3d jlog;
    pinocchio::Jlog3(angle, phi, jlog);
    const MatrixXd angular = point_jacobian(model, data, carrier, positions.row(arm).transpose()).bottomRows(3);
    const MatrixXd full = jlog.transpose() * angular;
    const Vector3d rate = jlog * omega;
    for (int a = 0; a < size(); ++a) J.row(row + a) = full.row(axes_[a]), r[row + a] = rate[axes_[a]];
  }
  void set_rotation(const Matrix3d &target) override { target_ = target, path_ = TargetPath(PathSpec()); }
  void target(RowsX3 &, Rows4 &R_target, double t) const override {
    const Eigen::Quaterniond quat(target_at(t));
    R_target.row(arm) << quat.x(), quat.y(), quat.z(), quat.w();
  }

 private:
  Matrix3d local_, target_;
  Vector3d weight_;
};

std::unique_ptr<Task> make_task(const TaskSpec &spec) {
  switch (spec.kind) {
    case TaskKind::point:
      return std::make_unique<PointTask>(spec);
    case TaskKind::orientation:
      return std::make_unique<OrientationTask>(spec);
  }
  throw std::invalid_argument("task kind is not compiled");
}

}  // namespace virtualarm
