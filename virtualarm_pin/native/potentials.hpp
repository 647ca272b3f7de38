// Potentials (law/potentials.py): Q and dQ/dtheta from the kinematics in data.
#pragma once

#include <memory>

#include "term.hpp"

namespace virtualarm {

enum class PotentialKind { none, joint_displacement, manipulability };  // law/potentials.py's POTENTIALS:
inline const std::vector<const char *> POTENTIAL_NAMES = {"none", "joint_displacement", "manipulability"};

struct PotentialSpec {
  PotentialKind kind = PotentialKind::none;
  double epsilon = 1, sign = 1;  // sign -1: maximised
  VectorXd q_start;              // Q2: theta(0)
  std::vector<PointSpec> points;  // Q3: one point and its axes per tip (a chain: the actual arm's)
};


class Potential {
 public:
  explicit Potential(const PotentialSpec &spec) : epsilon(spec.epsilon), sign(spec.sign) {}
  virtual ~Potential() = default;
  virtual double evaluate(const Model &, const Data &, const VectorXd &, VectorXd &gradient) const {
    gradient.setZero();  // Q1: a constant
    return epsilon;
  }
  const double epsilon, sign;
};

class JointDisplacement : public Potential {  // Q2 = 1/2 |theta(0) - theta|^2 + epsilon
 public:
  explicit JointDisplacement(const PotentialSpec &spec) : Potential(spec), q_start_(spec.q_start) {}
  double evaluate(const Model &model, const Data &, const VectorXd &q, VectorXd &gradient) const override {
    VectorXd d(model.nv);
    pinocchio::difference(model, q, q_start_, d);
    gradient = -d;
    return 0.5 * d.squaredNorm() + epsilon;
  }

 private:
  VectorXd q_start_;
};

class Manipulability : public Potential {  // Q3 = sum over the tips' points of sqrt(det(J J^T)) + epsilon
 public:
  explicit Manipulability(const PotentialSpec &spec) : Potential(spec), points_(spec.points) {}
  double evaluate(const Model &model, const Data &data, const VectorXd &, VectorXd &gradient) const override {
    gradient.setZero(model.nv);
    double w = 0;
    for (const PointSpec &point : points_) w += add(model, data, point, gradient);
    return w + epsilon;
  }

 private:
  // One point's w, its gradient added, through the point Hessian dJ_k/dtheta_j = omega_min(j,k) x
  // v_max(j,k) (on a tree too: the point Jacobian's columns are zero off its support, where the
  // smaller index is the ancestor).
  static double add(const Model &model, const Data &data, const PointSpec &point, VectorXd &gradient) {
    const MatrixXd full = point_jacobian(model, data, point.carrier, world_point(data, point));
    MatrixXd weights;
    const double w = manipulability(rows(full, point.axes), &weights);
    const int m = model.nv, l = static_cast<int>(point.axes.size());
    for (int j = 0; j < m; ++j) {
      double sum = 0;
      for (int k = 0; k < m; ++k) {
        const int lo = std::min(j, k), hi = std::max(j, k);
        const Vector3d h = full.col(lo).tail<3>().cross(full.col(hi).head<3>());
        for (int a = 0; a < l; ++a) sum += weights(a, k) * h[point.axes[a]];
      }
      gradient[j] += sum;
    }
    return w;
  }
  std::vector<PointSpec> points_;
};

std::unique_ptr<Potential> make_potential(const PotentialSpec &spec) {
  switch (spec.kind) {
    case PotentialKind::none:
      return std::make_unique<Potential>(spec);
    case PotentialKind::joint_displacement:
      return std::make_unique<JointDisplacement>(spec);
    case PotentialKind::manipulability:
      return std::make_unique<Manipulability>(spec);
  }
  throw std::invalid_argument("potential kind is not compiled");
}

// Every arm's use of Q (law/potentials.py's PotentialTerm), all n at once: -n lambda sign dQ/dtheta.
class PotentialTerm : public Term {
 public:
  PotentialTerm(const PotentialSpec &spec, int arms, int nv)
      : spec_(spec), potential_(make_potential(spec)), arms_(arms), gradient_(nv) {}
  void check(const Model &model, int) const override {
    if (spec_.kind == PotentialKind::joint_displacement && spec_.q_start.size() != model.nq)
      throw std::invalid_argument("q_start does not match the chain");
    for (const PointSpec &point : spec_.points) {
      if (spec_.kind == PotentialKind::manipulability && (point.carrier < 1 || point.carrier >= model.njoints))
        throw std::invalid_argument("carrier joint out of range");
      for (const int a : point.axes)
        if (a < 0 || a > 2) throw std::invalid_argument("axis out of range");
    }
  }
  void apply(const State &state, Forces &forces, Outputs &) override {
    forces.Q = potential_->evaluate(state.model, state.data, state.q, gradient_);
    forces.joint -= (arms_ * state.lam * potential_->sign) * gradient_;  // (9), summed over the arms
  }

 private:
  PotentialSpec spec_;
  std::unique_ptr<Potential> potential_;
  int arms_;
  VectorXd gradient_;
};

}  // namespace virtualarm
