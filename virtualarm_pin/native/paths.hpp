// Moving targets (law/paths.py): where a target is at time t, its rate and its acceleration.
#pragma once

#include "chain.hpp"

namespace virtualarm {

enum class PathKind { fixed, waypoints, circle };  // law/paths.py's PATHS:
inline const std::vector<const char *> PATH_NAMES = {"fixed", "waypoints", "circle"};

struct PathSpec {  // paths.py: where a target is at time t
  PathKind kind = PathKind::fixed;
  MatrixXd points;  // waypoints: one row each (a position, or a rotation row-major)
  VectorXd times;   // [s]
  bool min_jerk = true;
  Vector3d center = Vector3d::Zero(), u = Vector3d::UnitX(), w = Vector3d::UnitY();  // circle
  double radius = 0, frequency = 0, start = 0;  // [m], [Hz], [s]
};


class TargetPath {
 public:
  explicit TargetPath(const PathSpec &spec) : spec_(spec) {
    if (spec.kind == PathKind::waypoints && (spec.times.size() < 1 || spec.points.rows() != spec.times.size()))
      throw std::invalid_argument("waypoints need one time per point");
  }
  bool fixed() const { return spec_.kind == PathKind::fixed; }
  void position(double t, Vector3d &x, Vector3d &rate) const {
    if (spec_.kind == PathKind::circle) {
      const double omega = 2 * M_PI * spec_.frequency, angle = omega * std::max(t - spec_.start, 0.0);
      x = spec_.center + spec_.radius * (std::cos(angle) * spec_.u + std::sin(angle) * spec_.w);
      rate = (t > spec_.start ? spec_.radius * omega : 0.0) * (-std::sin(angle) * spec_.u + std::cos(angle) * spec_.w);
      return;
    }
    if (spec_.times.size() == 1) {
      x = spec_.points.row(0).transpose(), rate.setZero();
      return;
    }
    int i;
    double sigma, sigma_rate;
    segment(t, i, sigma, sigma_rate);
    const Vector3d a = spec_.points.row(i).transpose(), b = spec_.points.row(i + 1).transpose();
    x = a + sigma * (b - a);
    rate = sigma_rate * (b - a);
  }
  void rotation(double t, Matrix3d &R, Vector3d &omega) const {
    if (spec_.times.size() == 1) {
      R = row_rotation(0), omega.setZero();
      return;
    }
    int i;
    double sigma, sigma_rate;
    segment(t, i, sigma, sigma_rate);
    const Matrix3d a = row_rotation(i), b = row_rotation(i + 1);
    const Vector3d arc = pinocchio::log3(Matrix3d(b * a.transpose()));  // world frame
    R = pinocchio::exp3(Vector3d(sigma * arc)) * a;
    omega = sigma_rate * arc;
  }
  // d2X*/dt2 [m/s^2] of a position path, d omega*/dt [rad/s^2] of a rotation path (paths.py's acceleration).
  Vector3d acceleration(double t) const {
    if (spec_.kind == PathKind::circle) {
      if (t <= spec_.start) return Vector3d::Zero();
      Vector3d x, rate;
      position(t, x, rate);
      const double omega = 2 * M_PI * spec_.frequency;
      return -omega * omega * (x - spec_.center);
    }
    if (spec_.kind == PathKind::fixed || spec_.times.size() == 1) return Vector3d::Zero();
    int i;
    double sigma, sigma_rate, second;
    segment(t, i, sigma, sigma_rate, &second);
    if (spec_.points.cols() == 9)
      return second * pinocchio::log3(Matrix3d(row_rotation(i + 1) * row_rotation(i).transpose()));
    return second * (spec_.points.row(i + 1) - spec_.points.row(i)).transpose();
  }

 private:
  Matrix3d row_rotation(int i) const {
    Matrix3d R;
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) R(r, c) = spec_.points(i, 3 * r + c);
    return R;
  }
  // Segment i (of points i, i+1), sigma, d sigma/dt (and d2 sigma/dt2) at t; held before the
  // first time and after the last (a single waypoint: segment 0 of itself).
  void segment(double t, int &i, double &sigma, double &rate, double *second = nullptr) const {
    const VectorXd &times = spec_.times;
    const long k = times.size();
    if (second) *second = 0;
    if (t <= times[0]) {
      i = 0, sigma = 0, rate = 0;
      return;
    }
    if (t >= times[k - 1]) {
      i = static_cast<int>(k - 2), sigma = 1, rate = 0;
      return;
    }
    i = static_cast<int>(std::upper_bound(times.data(), times.data() + k, t) - times.data()) - 1;
    const double T = times[i + 1] - times[i], s = (t - times[i]) / T;
    if (spec_.min_jerk) {
      sigma = s * s * s * (10 - 15 * s + 6 * s * s);
      rate = 30 * s * s * (1 - 2 * s + s * s) / T;
      if (second) *second = (60 * s - 180 * s * s + 120 * s * s * s) / (T * T);
    } else {
      sigma = s, rate = 1 / T;
    }
  }
  PathSpec spec_;
};

}  // namespace virtualarm
