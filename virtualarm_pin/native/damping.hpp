// An arm's joint damping (law/damping.py, law/feedforward.py): B^i, diagonal or from a damping
// ratio, and the reference motion of its moving targets that the damping acts about.
#pragma once

#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/kinematics.hpp>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>

#include "chain.hpp"

namespace virtualarm {

// law/feedforward.py's FLOOR, GROWTH, ONSET: the inverses' damping mu^2 relative to G's largest
// eigenvalue, and the inverse condition number below which it grows.
constexpr double FEEDFORWARD_FLOOR = 1e-3, FEEDFORWARD_GROWTH = 0.1, FEEDFORWARD_ONSET = 0.1;

struct RatioSpec {  // damping.py's DampingRatio (ratio 0: the arm's damping is its diagonal)
  double ratio = 0, floor = 0.5;
};

// damping.py's SPRING_FLOOR and FREE: the least damping of a spring mode, and the slowest spring
// mode, as parts of the fastest.
constexpr double SPRING_FLOOR = 0.1, FREE_MODE = 1e-6;

// B = 2 zeta (c_n M + sum_k (max(omega_k, c_s) - c_n) / omega_k^2 m_k m_k^T), m_k = J^T W^1/2 v_k,
// (omega_k^2, v_k) the eigenpairs of W^1/2 J M^-1 J^T W^1/2, c_n = f omega_max, c_s = 0.1
// omega_max (damping.py).
inline MatrixXd ratio_damping(const RatioSpec &spec, const MatrixXd &M, const Eigen::LLT<MatrixXd> &mass,
                              const MatrixXd &J, const VectorXd &weights) {
  const MatrixXd root = weights.cwiseSqrt().asDiagonal() * J;  // W^1/2 J
  const Eigen::SelfAdjointEigenSolver<MatrixXd> modes(root * mass.solve(root.transpose()));
  const VectorXd omega = modes.eigenvalues().cwiseMax(0.0).cwiseSqrt();
  const double top = omega.maxCoeff(), free = spec.floor * top, least = SPRING_FLOOR * top;
  MatrixXd B = free * M;
  for (int k = 0; k < omega.size(); ++k) {
    if (!(omega[k] > FREE_MODE * top)) continue;
    const VectorXd m = root.transpose() * modes.eigenvectors().col(k);
    B.noalias() += ((std::max(omega[k], least) - free) / (omega[k] * omega[k])) * m * m.transpose();
  }
  return 2.0 * spec.ratio * B;
}

// (G + mu^2 I)^-1 rhs, mu^2 = lambda_max (nu_0^2 + nu^2 max(0, 1 - kappa^2 / kappa_0^2)),
// kappa^2 = lambda_min / lambda_max (feedforward.damped_solve).
inline VectorXd damped_solve(const MatrixXd &G, const VectorXd &rhs) {
  const VectorXd values = Eigen::SelfAdjointEigenSolver<MatrixXd>(G, Eigen::EigenvaluesOnly).eigenvalues();
  const double top = std::max(values[values.size() - 1], std::numeric_limits<double>::min());
  const double kappa2 = std::max(values[0], 0.0) / top;
  const double onset = FEEDFORWARD_ONSET * FEEDFORWARD_ONSET;
  const double mu2 = top * (FEEDFORWARD_FLOOR * FEEDFORWARD_FLOOR +
                            FEEDFORWARD_GROWTH * FEEDFORWARD_GROWTH * std::max(0.0, 1.0 - kappa2 / onset));
  return (G + mu2 * MatrixXd::Identity(G.rows(), G.cols())).ldlt().solve(rhs);
}

// (A^-1 J^T u, J^T u), u = (J A^-1 J^T + mu^2)^-1 rhs, for the weight A given by its Cholesky
// factor (feedforward.weighted_inverse).
inline std::pair<VectorXd, VectorXd> weighted_inverse(const MatrixXd &J, const Eigen::LLT<MatrixXd> &weight,
                                                      const VectorXd &rhs) {
  const MatrixXd spread = weight.solve(J.transpose());
  const VectorXd u = damped_solve(J * spread, rhs);
  return {spread * u, J.transpose() * u};
}

// The largest c <= 1 with |c v_j| <= limit_j on every joint (feedforward.velocity_scale).
inline double velocity_scale(const VectorXd &v, const VectorXd &limit) {
  double c = 1.0;
  for (int j = 0; j < v.size(); ++j)
    if (std::abs(v[j]) > limit[j]) c = std::min(c, limit[j] / std::abs(v[j]));
  return c;
}

}  // namespace virtualarm
