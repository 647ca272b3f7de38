// A point kept on a plane or a line (law/flats.py): e = N (p_0 - X), N the flat's orthonormal
// normals (a plane: one row; a line: two), energy 1/2 k |e|^2; its force k N^T e at the point, one
// world wrench on its carrier. It records the flat's point nearest the arm's point as X_target.
#pragma once

#include <string>

#include "tasks.hpp"

namespace virtualarm {

class FlatTask : public AxisTask {
 public:
  FlatTask(const TaskSpec &spec, Outputs &outputs) : AxisTask(spec), point_(spec.vector("point")), slot_(outputs.index("X_target")) {
    for (int i = 0; spec.vectors.count("normal" + std::to_string(i)); ++i)
      normals_.push_back(spec.vector("normal" + std::to_string(i)));
    if (normals_.empty() || spec.weight.size() != static_cast<long>(normals_.size()))
      throw std::invalid_argument(spec.kind + " task needs one weight per normal");
  }
  int size() const override { return static_cast<int>(normals_.size()); }
  bool moving() const override { return false; }
  // Its weights: one per normal [N/m].
  void weights(VectorXd &w, int row) const override { w.segment(row, size()) = spec_.weight; }
  void apply(const State &state, Forces &forces, Outputs &outputs) override {
    const Vector3d p = state.positions.row(arm_).transpose();
    Vector3d f = Vector3d::Zero(), nearest = p;
    for (int k = 0; k < size(); ++k) {
      const double e = normals_[k].dot(point_ - p);
      f += spec_.weight[k] * e * normals_[k];
      nearest += e * normals_[k];
      forces.arm_energy[arm_] += 0.5 * spec_.weight[k] * e * e;
    }
    forces.wrench.row(carrier_).head<3>() += f.transpose();
    forces.wrench.row(carrier_).tail<3>() += p.cross(f).transpose();
    Eigen::Map<Vector3d>(outputs.row(slot_, arm_)) = nearest;
  }
  void rows(const State &state, MatrixXd &J, VectorXd &r, int row) const override {  // N J_X, r = 0
    const MatrixXd linear =
        point_jacobian(state.model, state.data, carrier_, state.positions.row(arm_).transpose()).topRows(3);
    for (int k = 0; k < size(); ++k) J.row(row + k) = normals_[k].transpose() * linear, r[row + k] = 0;
  }
  void accelerations(const State &, const Data &motion, double, VectorXd &out, int row) const override {
    const Vector3d drift = point_acceleration(motion, carrier_, spec_.point.local).first;
    for (int k = 0; k < size(); ++k) out[row + k] = -normals_[k].dot(drift);
  }
  void set_target(const Vector3d &target) override { point_ = target; }
  void reset() override { point_ = spec_.vector("point"); }

 private:
  Vector3d point_;
  std::vector<Vector3d> normals_;
  int slot_;
};

}  // namespace virtualarm
