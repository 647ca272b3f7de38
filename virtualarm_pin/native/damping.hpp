// An arm's joint damping (law/damping.py, law/feedforward.py): one piece whatever its kind (a
// diagonal, a damping ratio), and the reference motion of its moving targets that it acts about.
// The loop holds one ArmDamping per arm and never asks which kind it is.
#pragma once

#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/joint-configuration.hpp>
#include <pinocchio/algorithm/kinematics.hpp>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>

#include "dynamics.hpp"
#include "term.hpp"

namespace virtualarm {

// law/feedforward.py's FLOOR, GROWTH, ONSET: the inverses' damping mu^2 relative to G's largest
// eigenvalue, and the inverse condition number below which it grows.
constexpr double FEEDFORWARD_FLOOR = 1e-3, FEEDFORWARD_GROWTH = 0.1, FEEDFORWARD_ONSET = 0.1;
// law/hold.py's HOLD [rad or m]: how far a joint may move before what an arm holds is computed anew.
constexpr double HOLD = 0.01;

struct DampingSpec {  // law/damping.py's Damping.compiled()
  std::string kind = "diagonal";  // "diagonal" or "ratio" (DAMPING_NAMES)
  VectorXd diagonal;              // a diagonal's b [N m s/rad]
  double ratio = 0, floor = 0.5;  // a ratio's zeta and floor f
  std::vector<int> branch;  // the velocity indices B lands on (Ratio.branch; empty: all)
  std::vector<int> own;     // a relation's: its own point's branch (Ratio.own; empty: none)
  bool feedforward = true;  // damp about its moving targets' reference motion (VirtualArm.feedforward)
};
inline const std::vector<const char *> DAMPING_NAMES = {"diagonal", "ratio"};

// damping.py's SPRING_FLOOR and FREE: the least damping of a spring mode, and the slowest spring
// mode, as parts of the fastest.
constexpr double SPRING_FLOOR = 0.01, FREE_MODE = 1e-6;

// A symmetric G's eigenvalues, ascending, and its eigenvectors where ``vectors`` (else empty):
// a point's 3 x 3 Gram matrix by the closed form (6x faster than the iterative solver).
inline std::pair<VectorXd, MatrixXd> gram_eigen(const MatrixXd &G, bool vectors) {
  const int options = vectors ? Eigen::ComputeEigenvectors : Eigen::EigenvaluesOnly;
  if (G.rows() == 3) {
    Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> direct;
    direct.computeDirect(Eigen::Matrix3d(G), options);
    return {direct.eigenvalues(), vectors ? MatrixXd(direct.eigenvectors()) : MatrixXd()};
  }
  const Eigen::SelfAdjointEigenSolver<MatrixXd> solver(G, options);
  return {solver.eigenvalues(), vectors ? solver.eigenvectors() : MatrixXd()};
}

// For each mode k (a column of `vectors`), the fastest omega among the modes of its group: the
// group (the task, groups[row]) whose rows hold most of v_k, ties to the first (damping._group_tops).
inline VectorXd group_tops(const VectorXd &omega, const MatrixXd &vectors, const Eigen::VectorXi &groups) {
  const int count = groups.size() ? groups.maxCoeff() + 1 : 1;
  Eigen::VectorXi owner(omega.size());
  VectorXd tops = VectorXd::Zero(count);
  for (int k = 0; k < omega.size(); ++k) {
    VectorXd share = VectorXd::Zero(count);
    for (int r = 0; r < groups.size(); ++r) share[groups[r]] += vectors(r, k) * vectors(r, k);
    share.maxCoeff(&owner[k]);
    tops[owner[k]] = std::max(tops[owner[k]], omega[k]);
  }
  VectorXd out(omega.size());
  for (int k = 0; k < omega.size(); ++k) out[k] = tops[owner[k]];
  return out;
}

// B = 2 zeta (c_n M + sum_k (max(omega_k, c_s,k) - c_n) / omega_k^2 m_k m_k^T), m_k = J^T W^1/2 v_k,
// (omega_k^2, v_k) the eigenpairs of W^1/2 J M^-1 J^T W^1/2, c_n = floor omega_max, c_s,k = 0.1
// times the fastest mode of k's own task (damping.py's Ratio._springs); `top` gets omega_max.
inline MatrixXd ratio_damping(double ratio, double floor, const MatrixXd &M, const Eigen::LLT<MatrixXd> &mass,
                              const MatrixXd &J, const VectorXd &weights, const Eigen::VectorXi &groups,
                              double &top) {
  const MatrixXd root = weights.cwiseSqrt().asDiagonal() * J;  // W^1/2 J
  const auto [values, vectors] = gram_eigen(root * mass.solve(root.transpose()), true);
  const VectorXd omega = values.cwiseMax(0.0).cwiseSqrt();
  top = omega.maxCoeff();
  const double free = floor * top;
  const VectorXd least = SPRING_FLOOR * group_tops(omega, vectors, groups);
  MatrixXd B = free * M;
  for (int k = 0; k < omega.size(); ++k) {
    if (!(omega[k] > FREE_MODE * top)) continue;
    const VectorXd m = root.transpose() * vectors.col(k);
    B.noalias() += ((std::max(omega[k], least[k]) - free) / (omega[k] * omega[k])) * m * m.transpose();
  }
  return 2.0 * ratio * B;
}

// (G + mu^2 I)^-1 rhs, mu^2 = lambda_max (nu_0^2 + nu^2 max(0, 1 - kappa^2 / kappa_0^2)),
// kappa^2 = lambda_min / lambda_max (feedforward.damped_solve).
template <typename Rhs>
inline Rhs damped_solve(const MatrixXd &G, const Rhs &rhs) {
  const VectorXd values = gram_eigen(G, false).first;
  if (!(values[values.size() - 1] > 0)) return Rhs::Zero(rhs.rows(), rhs.cols());  // J = 0: nothing to invert
  const double top = values[values.size() - 1];
  const double kappa2 = std::max(values[0], 0.0) / top;
  const double onset = FEEDFORWARD_ONSET * FEEDFORWARD_ONSET;
  const double mu2 = top * (FEEDFORWARD_FLOOR * FEEDFORWARD_FLOOR +
                            FEEDFORWARD_GROWTH * FEEDFORWARD_GROWTH * std::max(0.0, 1.0 - kappa2 / onset));
  return (G + mu2 * MatrixXd::Identity(G.rows(), G.cols())).ldlt().solve(rhs);
}

// A^+ rhs for a symmetric positive semi-definite A (feedforward.psd_solve): its pseudo-inverse,
// eigenvalues below PSD_CUTOFF of the largest taken as zero (a damping that leaves a relation's
// free modes, or a point that cannot move, undamped); A = 0 gives zero.
constexpr double PSD_CUTOFF = 1e-12;
inline MatrixXd psd_solve(const MatrixXd &A, const MatrixXd &rhs) {
  const Eigen::SelfAdjointEigenSolver<MatrixXd> eigen(A);
  const VectorXd &values = eigen.eigenvalues();
  const double top = values.size() ? values[values.size() - 1] : 0.0;
  VectorXd inverse = VectorXd::Zero(values.size());
  for (int k = 0; k < values.size(); ++k)
    if (top > 0 && values[k] > PSD_CUTOFF * top) inverse[k] = 1.0 / values[k];
  const MatrixXd &V = eigen.eigenvectors();
  return V * inverse.asDiagonal() * (V.transpose() * rhs);
}

// A^+ (nv, nv) of a PSD weight A on the arm's branch alone, zero elsewhere (its damping lands
// there only; empty branch: every joint): feedforward.branch_inverse.
inline MatrixXd branch_inverse(const MatrixXd &A, const std::vector<int> &branch) {
  if (branch.empty()) return psd_solve(A, MatrixXd::Identity(A.rows(), A.cols()));
  const int k = static_cast<int>(branch.size());
  MatrixXd inverse = MatrixXd::Zero(A.rows(), A.cols());
  inverse(branch, branch) = psd_solve(A(branch, branch), MatrixXd::Identity(k, k));
  return inverse;
}

// (A^+ J^T u, J^T u), u = S (S J A^+ J^T S + mu^2)^-1 S rhs with S = diag(sqrt(stiffness)) (the
// rows weighted by their springs, where mu's onset is measured): feedforward.weighted_solve.
inline std::pair<VectorXd, VectorXd> weighted_solve(const MatrixXd &J, const MatrixXd &inverse, const VectorXd &rhs,
                                                    const VectorXd &stiffness) {
  const MatrixXd spread = inverse * J.transpose();
  const VectorXd root = stiffness.cwiseSqrt();
  const MatrixXd G = root.asDiagonal() * (J * spread) * root.asDiagonal();
  const VectorXd u = root.asDiagonal() * damped_solve<VectorXd>(G, root.asDiagonal() * rhs);
  return {spread * u, J.transpose() * u};
}

// feedforward.SPREAD_PASSES: the passes that weight the joints away from their velocity limits.
constexpr int SPREAD_PASSES = 3;

// feedforward.spread_solve: weighted_solve, solved again with each joint j that is asked for more
// than limit_j weighted by d_j = |v_j| / limit_j (products over the passes; the metric D A D, its
// inverse D^-1 A^+ D^-1). `weights` gets d (empty: no joint was over).
inline std::pair<VectorXd, VectorXd> spread_solve(const MatrixXd &J, const MatrixXd &inverse, const VectorXd &rhs,
                                                  const VectorXd &stiffness, const VectorXd &limit,
                                                  VectorXd &weights) {
  auto out = weighted_solve(J, inverse, rhs, stiffness);
  weights.resize(0);
  for (int pass = 0; pass < SPREAD_PASSES; ++pass) {
    const VectorXd over = out.first.cwiseAbs().cwiseQuotient(limit);
    if (!(over.maxCoeff() > 1.0)) break;
    const VectorXd step = over.cwiseMax(1.0);
    weights = weights.size() ? VectorXd(weights.cwiseProduct(step)) : step;
    const VectorXd scale = weights.cwiseInverse();
    out = weighted_solve(J, scale.asDiagonal() * inverse * scale.asDiagonal(), rhs, stiffness);
  }
  return out;
}

// damping.self_motion: N = M - J^T (J M^-1 J^T + mu^2)^-1 J, zero on every motion of the point.
inline MatrixXd self_motion(const MatrixXd &M, const MatrixXd &J) {
  const MatrixXd spread = Eigen::LLT<MatrixXd>(M).solve(J.transpose());
  return M - J.transpose() * damped_solve<MatrixXd>(J * spread, J);
}

// An arm's B from its ratio (DampingRatio.matrix): on its branch alone (M and J taken there, B
// zero elsewhere) where it has one; with a relative task (`own` given, `point` its point's
// Jacobian), the relation's free modes undamped and its own branch's self-motion at the floor.
inline MatrixXd branch_damping(const DampingSpec &spec, const MatrixXd &M, const Eigen::LLT<MatrixXd> &mass,
                               const MatrixXd &J, const VectorXd &weights, const Eigen::VectorXi &groups,
                               const MatrixXd &point) {
  const auto all = Eigen::placeholders::all;
  const double floor = spec.own.empty() ? spec.floor : 0.0;
  double top = 0;
  MatrixXd B;
  if (spec.branch.empty()) {
    B = ratio_damping(spec.ratio, floor, M, mass, J, weights, groups, top);
  } else {
    const MatrixXd M_S = M(spec.branch, spec.branch), J_S = J(all, spec.branch);
    B = MatrixXd::Zero(M.rows(), M.cols());
    B(spec.branch, spec.branch) =
        ratio_damping(spec.ratio, floor, M_S, Eigen::LLT<MatrixXd>(M_S), J_S, weights, groups, top);
  }
  if (!spec.own.empty()) {
    const MatrixXd M_A = M(spec.own, spec.own), J_A = point(all, spec.own);
    const MatrixXd N = self_motion(M_A, J_A);
    B(spec.own, spec.own) += (2.0 * spec.ratio * spec.floor * top) * N;
  }
  return B;
}

// The largest c <= 1 with |c v_j| <= limit_j on every joint (feedforward.velocity_scale).
inline double velocity_scale(const VectorXd &v, const VectorXd &limit) {
  double c = 1.0;
  for (int j = 0; j < v.size(); ++j)
    if (std::abs(v[j]) > limit[j]) c = std::min(c, limit[j] / std::abs(v[j]));
  return c;
}

// B^i of one kind (law/damping.py's Damping): from the mass matrix M (mass: its factor), its
// tasks' stacked rows J and weights W (`groups`: each row's task), and its point's Jacobian (3 x nv,
// where needs_point()).
class Damping {
 public:
  virtual ~Damping() = default;
  virtual MatrixXd matrix(const MatrixXd &M, const Eigen::LLT<MatrixXd> &mass, const MatrixXd &J, const VectorXd &W,
                          const Eigen::VectorXi &groups, const MatrixXd &point) const = 0;
  // Where B^i is the same diagonal at every posture: it (the loop sums it once); else nullptr.
  virtual const VectorXd *constant() const { return nullptr; }
  virtual bool needs_point() const { return false; }
  // Whether the feedforward's reference acceleration takes B's metric (Damping.reference_metric
  // "damping"), else M's ("mass").
  virtual bool reference_in_damping() const = 0;
  // The velocity indices B^i lands on (empty: all).
  virtual const std::vector<int> &branch() const = 0;
};

class DiagonalDamping : public Damping {  // damping.Diagonal
 public:
  explicit DiagonalDamping(const DampingSpec &spec) : diagonal_(spec.diagonal) {}
  MatrixXd matrix(const MatrixXd &, const Eigen::LLT<MatrixXd> &, const MatrixXd &, const VectorXd &,
                  const Eigen::VectorXi &, const MatrixXd &) const override {
    return diagonal_.asDiagonal();
  }
  const VectorXd *constant() const override { return &diagonal_; }
  bool reference_in_damping() const override { return true; }
  const std::vector<int> &branch() const override { return all_; }

 private:
  VectorXd diagonal_;
  std::vector<int> all_;
};

class RatioDamping : public Damping {  // damping.Ratio
 public:
  explicit RatioDamping(const DampingSpec &spec) : spec_(spec) {
    if (!(spec.ratio > 0)) throw std::invalid_argument("a damping ratio must be positive");
  }
  MatrixXd matrix(const MatrixXd &M, const Eigen::LLT<MatrixXd> &mass, const MatrixXd &J, const VectorXd &W,
                  const Eigen::VectorXi &groups, const MatrixXd &point) const override {
    return branch_damping(spec_, M, mass, J, W, groups, point);
  }
  bool needs_point() const override { return !spec_.own.empty(); }
  bool reference_in_damping() const override { return false; }
  const std::vector<int> &branch() const override { return spec_.branch; }

 private:
  DampingSpec spec_;
};

inline std::unique_ptr<Damping> make_damping(const DampingSpec &spec, int nv) {
  for (const int j : spec.branch)
    if (j < 0 || j >= nv) throw std::invalid_argument("a damping's branch is out of range");
  for (const int j : spec.own)
    if (j < 0 || j >= nv) throw std::invalid_argument("a damping's own branch is out of range");
  if (spec.kind == "diagonal") {
    if (spec.diagonal.size() != nv) throw std::invalid_argument("a diagonal damping does not match the chain");
    return std::make_unique<DiagonalDamping>(spec);
  }
  if (spec.kind == "ratio") return std::make_unique<RatioDamping>(spec);
  throw std::invalid_argument("damping kind " + spec.kind + " is not compiled");
}

// One arm's damping in the loop (law/subsystem.py's Subsystem.law and _held_at): -B^i v and,
// about its moving targets, their reference motion's torque, from what it holds while the
// posture stays within HOLD of where it was computed (law/hold.py's Held).
class ArmDamping {
 public:
  ArmDamping(int arm, std::unique_ptr<Damping> damping, std::vector<const Task *> tasks, bool feedforward)
      : arm_(arm), damping_(std::move(damping)), tasks_(std::move(tasks)) {
    for (const Task *task : tasks_) rows_ += task->size(), feedforward_ = feedforward_ || task->moving();
    feedforward_ = feedforward_ && feedforward;
  }
  int arm() const { return arm_; }
  // Its diagonal where it does no work per step (a constant B^i and no moving target), else nullptr.
  const VectorXd *constant() const { return feedforward_ ? nullptr : damping_->constant(); }
  bool needs_point() const { return damping_->needs_point(); }
  void release() { held_ = false; }
  // Whether what it holds is to be computed anew at posture q (`moved`: scratch, nv).
  bool stale(const Model &model, const VectorXd &q, VectorXd &moved) const {
    if (!held_) return true;
    pinocchio::difference(model, q_, q, moved);
    return moved.cwiseAbs().maxCoeff() > HOLD;
  }
  // What it holds, computed at the posture of `state` (M and its factor there; `point` its
  // point's Jacobian where needs_point()).
  void hold(const State &state, const MatrixXd &M, const Eigen::LLT<MatrixXd> &mass, const MatrixXd &point) {
    MatrixXd J(rows_, state.model.nv);
    VectorXd r(rows_), weights(rows_);
    Eigen::VectorXi groups(rows_);
    int row = 0, group = 0;
    for (const Task *task : tasks_) {
      task->rows(state, J, r, row), task->weights(weights, row);
      groups.segment(row, task->size()).setConstant(group++);
      row += task->size();
    }
    B_ = damping_->matrix(M, mass, J, weights, groups, point);
    if (feedforward_) {
      inverse_ = branch_inverse(B_, damping_->branch()), M_ = M;
      if (rates_.rows() != M.rows())  // the rates' metric, a constant: once
        rates_ = branch_inverse(MatrixXd::Identity(M.rows(), M.cols()), damping_->branch());
      metric_ = damping_->reference_in_damping() ? inverse_ : MatrixXd(mass.solve(MatrixXd::Identity(M.rows(), M.cols())));
    }
    q_ = state.q, held_ = true;
  }
  // tau -= B^i v; about moving targets, tau += B theta_dot* + M theta_ddot* + C(theta, theta_dot*) theta_dot*.
  void apply(const State &state, const VectorXd &v, VectorXd &tau, Dynamics &dynamics, const VectorXd &limit) {
    tau.noalias() -= B_ * v;
    if (!feedforward_) return;
    J_.resize(rows_, state.model.nv), r_.resize(rows_), a_.resize(rows_), w_.resize(rows_);
    int row = 0;
    for (const Task *task : tasks_) task->rows(state, J_, r_, row), task->weights(w_, row), row += task->size();
    r_ *= state.pace;  // the target's rate on the tank's clock
    v_ref_ = spread_solve(J_, rates_, r_, w_, limit, spread_).first;  // least-norm rates on the branch
    f_ = B_ * v_ref_;
    const double c = velocity_scale(v_ref_, limit), paced = c * state.pace;
    v_ref_ *= c;
    const VectorXd &coriolis = dynamics.reference_motion(state.model, state.data, v_ref_);
    row = 0;
    for (const Task *task : tasks_)
      task->accelerations(state, dynamics.motion(), paced * paced, a_, row), row += task->size();
    if (spread_.size()) {
      const VectorXd scale = spread_.cwiseInverse();
      tau.noalias() += M_ * weighted_solve(J_, scale.asDiagonal() * metric_ * scale.asDiagonal(), a_, w_).first;
    } else {
      tau.noalias() += M_ * weighted_solve(J_, metric_, a_, w_).first;
    }
    tau += c * f_ + coriolis;
  }

 private:
  int arm_, rows_ = 0;
  std::unique_ptr<Damping> damping_;
  std::vector<const Task *> tasks_;  // its tasks, in the loop's order
  bool feedforward_ = false;          // a moving target it follows
  VectorXd spread_;                   // the joints' weights away from their velocity limits (empty: none)
  bool held_ = false;
  VectorXd q_;
  MatrixXd B_, inverse_, M_, metric_, rates_;  // B, B^+ on its branch, M, B^+ or M^-1 (law/hold.py), the rates' metric (I on the branch)
  MatrixXd J_;                // scratch: its tasks' rows
  VectorXd r_, a_, w_, v_ref_, f_;  // scratch: rates, reference acceleration, weights, theta_dot*, B theta_dot*
};

}  // namespace virtualarm
