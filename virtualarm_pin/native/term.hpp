// The term interface (law/terms.py): everything that adds torque and energy to the law is a
// term. The loop evaluates its terms in order and never names a kind; each kind is one class
// behind this interface, and declares the arrays it records.
#pragma once

#include <limits>
#include <string>
#include <vector>

#include "chain.hpp"

namespace virtualarm {

// Where a term's energy counts (law/terms.py's CHANNELS): a task spring (delta, E), the
// potential (n lambda Q), a guard (U: a limit, a repulsion).
enum class Channel { task, potential, guard };

// A recorded array a kind writes (law/terms.py's Field): per arm `width` values, or `width`
// values per sample; `fill` where no term writes; `min`: the smallest of the terms' values.
struct FieldSpec {
  std::string name;
  int width = 1;
  bool per_arm = true;
  double fill = std::numeric_limits<double>::quiet_NaN();
  bool min = false;
};

// The kinds' recorded values at one state: one flat buffer per field, in the order of `fields`.
class Outputs {
 public:
  Outputs() = default;
  Outputs(const std::vector<FieldSpec> &fields, int n) : fields_(fields) {
    for (const FieldSpec &f : fields) values_.push_back(VectorXd::Constant((f.per_arm ? n : 1) * f.width, f.fill));
  }
  int index(const std::string &name) const {
    for (size_t i = 0; i < fields_.size(); ++i)
      if (fields_[i].name == name) return static_cast<int>(i);
    throw std::invalid_argument("no recorded field " + name);
  }
  double *row(int field, int arm) { return values_[field].data() + arm * fields_[field].width; }
  // The "min" fields back to their fill (before each evaluation).
  void start() {
    for (size_t i = 0; i < fields_.size(); ++i)
      if (fields_[i].min) values_[i].setConstant(fields_[i].fill);
  }
  const std::vector<FieldSpec> &fields() const { return fields_; }
  const VectorXd &values(int field) const { return values_[field]; }

 private:
  std::vector<FieldSpec> fields_;
  std::vector<VectorXd> values_;
};

// What a term reads: the kinematics in `data` (computeJointJacobians done), the arms' points
// (world, n x 3), the moving targets' clock at the state [s], the multiplier lambda, the clock's
// pace (the energy tank's sigma, tank.hpp: the targets' rates are pace times their paths').
struct State {
  const Model &model;
  const Data &data;
  const VectorXd &q, &v;
  const RowsX3 &positions;
  double t, lam, pace = 1;
};

// What the terms add to.
struct Forces {
  Wrenches wrench;      // world wrenches (force at the world origin, moment about it) per joint: the tasks'
  VectorXd joint;       // joint-space generalized forces of the other terms [N m]
  VectorXd arm_energy;  // each arm's task-spring energy E^i [J]
  double Q = 0, U = 0;  // the potential Q(theta), the guards' energy [J]
};

class Task;

class Term {
 public:
  virtual ~Term() = default;
  // Add its force and energy at `state` (a task: to forces.wrench and its arm's energy), and
  // write its kind's fields into `outputs`.
  virtual void apply(const State &state, Forces &forces, Outputs &outputs) = 0;
  // Refuse a spec that does not fit the chain (indices out of range), by throwing.
  virtual void check(const Model &, int /*arms*/) const {}
  // The task it is (its spring counts in delta and E), or none.
  virtual Task *task() { return nullptr; }
  // Obstacle ``index`` moved to (rotation, position) in the world (the step API's set_obstacle).
  virtual void move_obstacle(int /*index*/, const Matrix3d &, const Vector3d &) {}
  // A guard the live subsystems take over from a dropped one (law/terms.py's Term.spread), and
  // the factor its share is multiplied by meanwhile (n / live nodes; 1 otherwise).
  virtual bool spread() const { return false; }
  virtual void set_scale(double) {}
  // Back to the spec's targets (the step API's reset).
  virtual void reset() {}
};

// A task of arm `arm()` with `size()` error rows (law/tasks.py's Task). What the damping ratio
// and the feedforward of moving targets read of it is pure virtual: a task kind that leaves one
// out does not compile.
class Task : public Term {
 public:
  Task *task() final { return this; }
  virtual int arm() const = 0;
  virtual int size() const = 0;
  virtual bool moving() const = 0;
  // Its Jacobian rows J = -de/dtheta and its target's rate r (de/dt = r - J theta_dot) from row `row` on.
  virtual void rows(const State &, MatrixXd &J, VectorXd &r, int row) const = 0;
  // Its weights W from row `row` on (the damping ratio's K = J^T W J).
  virtual void weights(VectorXd &, int row) const = 0;
  // The rows a of J theta_ddot* = a (law/tasks.py's Task.acceleration): `scale` times its
  // target's part of d2e/dt2 less the drift Jdot theta_dot*, `motion` holding
  // forwardKinematics(q, theta_dot*, 0).
  virtual void accelerations(const State &, const Data &motion, double scale, VectorXd &, int row) const = 0;
  // A new fixed target of its kind (the step API's set_target): a position [m] or a rotation
  // (world); a task of the other kind leaves it.
  virtual void set_target(const Vector3d &) {}
  virtual void set_weight(const VectorXd &) {}
  virtual void set_rotation(const Matrix3d &) {}
};

}  // namespace virtualarm
