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
  PointSpec point;               // Q3: the actual arm's point and axes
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

class Manipulability : public Potential {  // Q3 = sqrt(det(J J^T)) + epsilon
 public:
  explicit Manipulability(const PotentialSpec &spec) : Potential(spec), point_(spec.point) {}
  // Gradient through the point Hessian dJ_k/dtheta_j = omega_min(j,k) x v_max(j,k).
  double evaluate(const Model &model, const Data &data, const VectorXd &, VectorXd &gradient) const override {
    const MatrixXd full = point_jacobian(model, data, point_.carrier, world_point(data, point_));
    MatrixXd weights;
    const double w = manipulability(rows(full, point_.axes), &weights);
    const int m = model.nv, l = static_cast<int>(point_.axes.size());
    for (int j = 0; j < m; ++j) {
      double sum = 0;
      for (int k = 0; k < m; ++k) {
        const int lo = std::min(j, k), hi = std::max(j, k);
        const Vector3d h = full.col(lo).tail<3>().cross(full.col(hi).head<3>());
        for (int a = 0; a < l; ++a) sum += weights(a, k) * h[point_.axes[a]];
      }
      gradient[j] = sum;
    }
    return w + epsilon;
  }

 private:
  PointSpec point_;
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
    if (spec_.kind == PotentialKind::manipulability && (spec_.point.carrier < 1 || spec_.point.carrier >= model.njoints))
      throw std::invalid_argument("carrier joint out of range");
    for (const int a : spec_.point.axes)
      if (a < 0 || a > 2) throw std::invalid_argument("axis out of range");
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
