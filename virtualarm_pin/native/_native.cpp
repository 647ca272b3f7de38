// The closed loop of virtual arms in compiled code: the law of controller.py, tasks.py,
// potentials.py, multiplier.py and integrators.py (eqs. (8)-(13), (17)-(19)), on Pinocchio's
// header-only algorithms. This is the law's second implementation; the Python one is the
// reference, and the parity tests compare the two over every registered kind.
//
// native.py fills one LoopSpec (named fields) from a system; this module rebuilds the Pinocchio
// model from its joints (no shared library of Pinocchio is linked, so no ABI has to match) and
// runs whole simulations, writing every recorded sample straight into the arrays of
// record.py's FIELDS. A new task, potential or integrator is one class (or case) here, with its
// name in the enum that native.py maps the Python registries onto: a name missing here is
// refused there by name, and the Python loop runs.
//
// Units: SI throughout (m, rad, kg, N, N m, s).

#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#if __has_include(<pinocchio/multibody/model.hpp>)  // Pinocchio 3
#include <pinocchio/multibody/data.hpp>
#include <pinocchio/multibody/model.hpp>
#else  // Pinocchio 4
#include <pinocchio/multibody.hpp>
#endif
#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/energy.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/joint-configuration.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#if __has_include(<pinocchio/spatial/explog.hpp>)  // Pinocchio 3
#include <pinocchio/spatial/explog.hpp>
#else  // Pinocchio 4
#include <pinocchio/spatial.hpp>
#endif

#ifndef VIRTUALARM_NO_COAL  // obstacles: coal, the collision library that comes with Pinocchio (linked)
#include <coal/distance.h>
#include <coal/shape/convex.h>
#include <coal/shape/geometric_shapes.h>
#endif

#include <Eigen/QR>
#include <Eigen/SVD>
#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <memory>
#include <stdexcept>
#include <string>
#include <string_view>
#include <tuple>
#include <vector>

namespace py = pybind11;
using Eigen::Matrix3d;
using Eigen::Matrix4d;
using Eigen::MatrixXd;
using Eigen::Vector3d;
using Eigen::VectorXd;

using RowsX3 = Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>;
using Wrenches = Eigen::Matrix<double, Eigen::Dynamic, 6, Eigen::RowMajor>;  // per joint, world frame
using Rows4 = Eigen::Matrix<double, Eigen::Dynamic, 4, Eigen::RowMajor>;

namespace {

// The joint types a URDF serial chain can hold once loaded (robot.py refuses the others): a
// smaller variant than Pinocchio's default collection of 25, so far less code to compile
// (Pinocchio's model code needs the mimic joint in the variant; it is never built here).
template <typename _Scalar, int _Options>
struct ChainJointsTpl {
  typedef _Scalar Scalar;
  static constexpr int Options = _Options;
  typedef pinocchio::JointModelRevoluteTpl<Scalar, Options, 0> JointModelRX;
  typedef pinocchio::JointModelRevoluteTpl<Scalar, Options, 1> JointModelRY;
  typedef pinocchio::JointModelRevoluteTpl<Scalar, Options, 2> JointModelRZ;
  typedef pinocchio::JointModelRevoluteUnalignedTpl<Scalar, Options> JointModelRevoluteUnaligned;
  typedef pinocchio::JointModelRevoluteUnboundedTpl<Scalar, Options, 0> JointModelRUBX;
  typedef pinocchio::JointModelRevoluteUnboundedTpl<Scalar, Options, 1> JointModelRUBY;
  typedef pinocchio::JointModelRevoluteUnboundedTpl<Scalar, Options, 2> JointModelRUBZ;
  typedef pinocchio::JointModelRevoluteUnboundedUnalignedTpl<Scalar, Options> JointModelRevoluteUnboundedUnaligned;
  typedef pinocchio::JointModelPrismaticTpl<Scalar, Options, 0> JointModelPX;
  typedef pinocchio::JointModelPrismaticTpl<Scalar, Options, 1> JointModelPY;
  typedef pinocchio::JointModelPrismaticTpl<Scalar, Options, 2> JointModelPZ;
  typedef pinocchio::JointModelPrismaticUnalignedTpl<Scalar, Options> JointModelPrismaticUnaligned;
  typedef boost::variant<JointModelRX, JointModelRY, JointModelRZ, JointModelRevoluteUnaligned, JointModelRUBX,
                         JointModelRUBY, JointModelRUBZ, JointModelRevoluteUnboundedUnaligned, JointModelPX,
                         JointModelPY, JointModelPZ, JointModelPrismaticUnaligned,
                         boost::recursive_wrapper<pinocchio::JointModelMimicTpl<Scalar, Options, ChainJointsTpl>>>
      JointModelVariant;
  typedef boost::variant<
      pinocchio::JointDataRevoluteTpl<Scalar, Options, 0>, pinocchio::JointDataRevoluteTpl<Scalar, Options, 1>,
      pinocchio::JointDataRevoluteTpl<Scalar, Options, 2>, pinocchio::JointDataRevoluteUnalignedTpl<Scalar, Options>,
      pinocchio::JointDataRevoluteUnboundedTpl<Scalar, Options, 0>,
      pinocchio::JointDataRevoluteUnboundedTpl<Scalar, Options, 1>,
      pinocchio::JointDataRevoluteUnboundedTpl<Scalar, Options, 2>,
      pinocchio::JointDataRevoluteUnboundedUnalignedTpl<Scalar, Options>,
      pinocchio::JointDataPrismaticTpl<Scalar, Options, 0>, pinocchio::JointDataPrismaticTpl<Scalar, Options, 1>,
      pinocchio::JointDataPrismaticTpl<Scalar, Options, 2>, pinocchio::JointDataPrismaticUnalignedTpl<Scalar, Options>,
      boost::recursive_wrapper<pinocchio::JointDataMimicTpl<Scalar, Options, ChainJointsTpl>>>
      JointDataVariant;
};

using Model = pinocchio::ModelTpl<double, 0, ChainJointsTpl>;
using Data = pinocchio::DataTpl<double, 0, ChainJointsTpl>;
using Joints = ChainJointsTpl<double, 0>;
using JointModel = pinocchio::JointModelTpl<double, 0, ChainJointsTpl>;



// ---------------------------------------------------------------------------------------------
// The spec: what native.py fills in, field by field.

// mu of the damped pseudo-inverse of the velocity feedforward (controller.FEEDFORWARD_DAMPING).
constexpr double FEEDFORWARD_DAMPING = 1e-3;

// The kinds the compiled loop knows; their names are the Python registries' keys.
enum class TaskKind { point, orientation };
enum class PotentialKind { none, joint_displacement, manipulability };
enum class Integrator { semi_implicit_euler, rk4 };
enum class PathKind { fixed, waypoints, circle };

// Joint types of a chain, by Pinocchio's short name (robot.py's JOINT_KINDS must be among them).
const std::vector<std::string> JOINTS = {"RX",   "RY",   "RZ", "RevoluteUnaligned", "RUBX", "RUBY", "RUBZ",
                                         "RevoluteUnboundedUnaligned", "PX", "PY", "PZ", "PrismaticUnaligned"};

// The arrays of record.py's FIELDS that run() writes.
const std::vector<std::string> RECORDED = {"t", "q",   "v", "tau", "X", "X_target",       "R_err",  "R_target", "H",
                                           "V", "E",   "lam", "Q", "U", "manipulability", "E_arms", "alive",    "clearance"};

struct JointSpec {  // one chain joint: its type, axis, placement in its parent, its body's inertia
  std::string kind;
  Vector3d axis = Vector3d::Zero();
  Matrix4d placement = Matrix4d::Identity();
  double mass = 0;
  Vector3d com = Vector3d::Zero();
  Matrix3d inertia = Matrix3d::Zero();
};

struct PointSpec {  // a point on joint `carrier`, at `local` in that joint's frame
  int carrier = 0;
  Vector3d local = Vector3d::Zero();
  Matrix3d rotation = Matrix3d::Identity();  // the frame's orientation in that joint's frame
  std::vector<int> axes;  // controlled world axes
};

struct PathSpec {  // paths.py: where a target is at time t
  PathKind kind = PathKind::fixed;
  MatrixXd points;  // waypoints: one row each (a position, or a rotation row-major)
  VectorXd times;   // [s]
  bool min_jerk = true;
  Vector3d center = Vector3d::Zero(), u = Vector3d::UnitX(), w = Vector3d::UnitY();  // circle
  double radius = 0, frequency = 0, start = 0;  // [m], [Hz], [s]
};

struct TaskSpec {
  TaskKind kind = TaskKind::point;
  int arm = 0;  // the arm whose spring it is (E_arms, X_target)
  PointSpec point;
  Vector3d target = Vector3d::Zero();  // [m], world
  Matrix3d target_rotation = Matrix3d::Identity();  // R*, world (orientation tasks)
  VectorXd weight;                     // W, one per controlled axis [N/m or N m/rad]
  PathSpec path;                       // a moving target (fixed: target / target_rotation)
};

struct PotentialSpec {
  PotentialKind kind = PotentialKind::none;
  double epsilon = 1, sign = 1;  // sign -1: maximised
  VectorXd q_start;              // Q2: theta(0)
  PointSpec point;               // Q3: the actual arm's point and axes
};

struct BarrierSpec {  // limits.py: the joint-limit barrier U (no joints: off)
  std::vector<int> q_index, v_index;  // each limited joint's place in q and v
  VectorXd lower, upper;              // [rad or m]
  double margin = 0.1, stiffness = 100;  // d [rad or m], k [N m/rad or N/m]
  double share = 1;                      // the arms' summed shares of it (a node: its own)
};

struct ClampSpec {  // limits.py: the actuators' torque clamp
  VectorXd effort;  // |tau_j| <= effort_j [N m or N] (empty: no effort clamp; inf: that joint none)
  double rate = 0;  // |d tau_j / dt| <= rate [N m/s] (0: no rate limit)
};

struct ShapeSpec {  // obstacles.py: an obstacle (world pose) or a body of the robot (pose in its joint's frame)
  std::string shape;               // sphere, box, capsule, cylinder, convex
  std::vector<double> dimensions;  // radius | full edge lengths | radius, length [m]
  RowsX3 vertices;                 // a convex: the mesh's vertices (its hull is taken) [m]
  Matrix3d rotation = Matrix3d::Identity();
  Vector3d position = Vector3d::Zero();
  int joint = 0;  // a body's joint (0: the fixed base, counted in the clearance only)
  Vector3d centre = Vector3d::Zero();  // its bounding sphere: centre (world, or in the joint's frame)
  double bound = 0;                    // and radius [m] (the broad phase)
};

struct AvoidanceSpec {  // obstacles.py: the repulsion of the bodies this loop's arms watch (no obstacles: off)
  std::vector<ShapeSpec> obstacles, bodies;
  double distance = 0.1, gain = 1;  // d0 [m], gain [J]
};

struct MultiplierSpec {  // eqs. (17)-(19)
  double gmax = 50, s0 = 0.1, alpha = 1e-7;
  bool alpha_times_gprime = true;
};

struct SimSpec {
  Integrator integrator = Integrator::semi_implicit_euler;
  double dt = 1e-3, duration = 1;
  long steps = 1, record_every = 1;
  bool plant_gravity = false;  // the plant adds g(theta) to tau ([robot] gravity_compensation = "plant")
};

struct LoopSpec {
  std::vector<JointSpec> joints;
  VectorXd armature;
  Vector3d gravity = Vector3d(0, 0, -9.81);
  std::vector<PointSpec> arms;  // each arm's virtual end-effector (X)
  std::vector<TaskSpec> tasks;
  VectorXd damping;              // B = sum of the arms' B^i [N m s/rad]
  std::vector<VectorXd> arm_damping;  // each arm's B^i (the feedforward of moving targets)
  std::vector<bool> feedforward;      // per arm: damp theta_dot - theta_dot* when its target moves
  double gravity_total = 1;      // sum of the arms' gravity shares
  int actual = 0;                // the arm whose manipulability is recorded
  PotentialSpec potential;
  BarrierSpec barrier;
  AvoidanceSpec avoidance;
  ClampSpec clamp;
  MultiplierSpec multiplier;
  SimSpec sim;
};

// ---------------------------------------------------------------------------------------------
// Kinematic helpers

JointModel make_joint(const JointSpec &spec) {
  const std::string &kind = spec.kind;
  if (kind == "RX") return Joints::JointModelRX();
  if (kind == "RY") return Joints::JointModelRY();
  if (kind == "RZ") return Joints::JointModelRZ();
  if (kind == "RevoluteUnaligned") return Joints::JointModelRevoluteUnaligned(spec.axis);
  if (kind == "RUBX") return Joints::JointModelRUBX();
  if (kind == "RUBY") return Joints::JointModelRUBY();
  if (kind == "RUBZ") return Joints::JointModelRUBZ();
  if (kind == "RevoluteUnboundedUnaligned") return Joints::JointModelRevoluteUnboundedUnaligned(spec.axis);
  if (kind == "PX") return Joints::JointModelPX();
  if (kind == "PY") return Joints::JointModelPY();
  if (kind == "PZ") return Joints::JointModelPZ();
  if (kind == "PrismaticUnaligned") return Joints::JointModelPrismaticUnaligned(spec.axis);
  throw std::invalid_argument("joint type " + kind + " is not compiled");
}

Vector3d world_point(const Data &data, const PointSpec &point) { return data.oMi[point.carrier].act(point.local); }

// Linear (rows 0-2) and angular (rows 3-5) world-aligned Jacobian of the world point p on joint c.
MatrixXd point_jacobian(const Model &model, const Data &data, int c, const Vector3d &p) {
  const int cols = model.idx_vs[c] + model.nvs[c];
  MatrixXd J = MatrixXd::Zero(6, model.nv);
  for (int k = 0; k < cols; ++k) {
    const Vector3d lin = data.J.col(k).head<3>(), ang = data.J.col(k).tail<3>();
    J.col(k).head<3>() = lin + ang.cross(p);
    J.col(k).tail<3>() = ang;
  }
  return J;
}

MatrixXd rows(const MatrixXd &J, const std::vector<int> &axes) {
  MatrixXd out(axes.size(), J.cols());
  for (size_t a = 0; a < axes.size(); ++a) out.row(a) = J.row(axes[a]);
  return out;
}

// w = sqrt(det(J J^T)) = |det R| of the QR of J^T (l x m: a cheap, backward-stable product of
// the singular values, as potentials.manipulability), and, if asked, from the SVD J = U S V^T,
// w (J J^T)^-1 J = U diag(c) V^T with c_a the product of the other singular values: exact where
// one vanishes (potentials.manipulability_weights). w = 0 where l > m.
double manipulability(const MatrixXd &J, MatrixXd *weights = nullptr) {
  const auto l = J.rows();
  if (l > J.cols()) {
    if (weights) weights->setZero(l, J.cols());
    return 0.0;
  }
  if (!weights) return std::abs(Eigen::HouseholderQR<MatrixXd>(J.transpose()).matrixQR().diagonal().prod());
  const Eigen::JacobiSVD<MatrixXd> svd(J, Eigen::ComputeThinU | Eigen::ComputeThinV);
  const VectorXd &sigma = svd.singularValues();
  VectorXd cofactor = VectorXd::Ones(l);
  for (int a = 0; a < l; ++a)
    for (int b = 0; b < l; ++b)
      if (b != a) cofactor[a] *= sigma[b];
  *weights = svd.matrixU() * cofactor.asDiagonal() * svd.matrixV().transpose();
  return sigma.prod();
}

// ---------------------------------------------------------------------------------------------
// Tasks (tasks.py): each adds its world wrench (force at the world origin, moment about it) to
// its carrier joint; summed from the tip down and dotted with the joint Jacobian, the wrenches
// give sum_t J_t^T W_t e_t, eq. (10), for every arm at once.

// A target's path (paths.py): position or rotation at time t, and its rate.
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

 private:
  Matrix3d row_rotation(int i) const {
    Matrix3d R;
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) R(r, c) = spec_.points(i, 3 * r + c);
    return R;
  }
  // Segment i (of points i, i+1), sigma and d sigma/dt at t; held before the first time and
  // after the last (a single waypoint: segment 0 of itself).
  void segment(double t, int &i, double &sigma, double &rate) const {
    const VectorXd &times = spec_.times;
    const long k = times.size();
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
    } else {
      sigma = s, rate = 1 / T;
    }
  }
  PathSpec spec_;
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

// ---------------------------------------------------------------------------------------------
// Potentials (potentials.py): Q and dQ/dtheta from the kinematics in data.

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

// ---------------------------------------------------------------------------------------------
// Limits (limits.py): the joint-limit barrier U and the actuators' torque clamp

constexpr double CONTINUATION = 0.1;  // x_c = d / 10: below it U continues by its Taylor polynomial

// limits.barrier_profile: k/2 d^2 (d/x - 1)^2 for x < d, 0 beyond, its slope; returns false beyond d.
bool barrier_profile(double x, double d, double k, double &value, double &slope) {
  if (x >= d) return false;
  const double xc = CONTINUATION * d, rc = 1.0 / CONTINUATION, r = d / std::max(x, xc);
  value = 0.5 * k * d * d * (r - 1) * (r - 1), slope = -k * d * r * r * (r - 1);
  if (x < xc) {  // second-order Taylor continuation at x_c
    const double curvature = k * rc * rc * rc * (3 * rc - 2), h = x - xc;
    value += slope * h + 0.5 * curvature * h * h;
    slope += curvature * h;
  }
  return true;
}

class Barrier {
 public:
  explicit Barrier(const BarrierSpec &spec) : spec_(spec) {
    const size_t n = spec.q_index.size();
    if (spec.v_index.size() != n || static_cast<size_t>(spec.lower.size()) != n ||
        static_cast<size_t>(spec.upper.size()) != n)
      throw std::invalid_argument("barrier: q_index, v_index, lower and upper differ in length");
  }
  bool on() const { return !spec_.q_index.empty(); }
  double share() const { return spec_.share; }
  // U_j = k/2 d^2 (d/x - 1)^2 for x < d (x: distance to the nearer limit), 0 beyond; adds dU/dtheta.
  double evaluate(const VectorXd &q, VectorXd &gradient) const {
    double U = 0, value, slope;
    for (size_t i = 0; i < spec_.q_index.size(); ++i) {
      const double theta = q[spec_.q_index[i]], below = theta - spec_.lower[i], above = spec_.upper[i] - theta;
      const bool lower_side = below <= above;
      if (!barrier_profile(lower_side ? below : above, spec_.margin, spec_.stiffness, value, slope)) continue;
      U += value;
      gradient[spec_.v_index[i]] += lower_side ? slope : -slope;
    }
    return U;
  }

 private:
  BarrierSpec spec_;
};

#ifndef VIRTUALARM_NO_COAL
constexpr bool HAS_COAL = true;
constexpr double GJK_TOLERANCE = 1e-9;  // obstacles.GJK_TOLERANCE [m]

// obstacles.shape_geometry
std::shared_ptr<coal::ShapeBase> make_shape(const ShapeSpec &spec) {
  const auto &d = spec.dimensions;
  const size_t need = spec.shape == "sphere" ? 1 : spec.shape == "box" ? 3 : spec.shape == "convex" ? 0 : 2;
  if (d.size() != need) throw std::invalid_argument("shape " + spec.shape + " has the wrong number of dimensions");
  if (spec.shape == "sphere") return std::make_shared<coal::Sphere>(d[0]);
  if (spec.shape == "box") return std::make_shared<coal::Box>(d[0], d[1], d[2]);
  if (spec.shape == "capsule") return std::make_shared<coal::Capsule>(d[0], d[1]);
  if (spec.shape == "cylinder") return std::make_shared<coal::Cylinder>(d[0], d[1]);
  if (spec.shape != "convex") throw std::invalid_argument("shape " + spec.shape + " is not compiled");
  auto points = std::make_shared<std::vector<coal::Vec3s>>();
  for (Eigen::Index i = 0; i < spec.vertices.rows(); ++i) points->push_back(spec.vertices.row(i).transpose());
  return std::shared_ptr<coal::ShapeBase>(
      coal::ConvexBase::convexHull(points, static_cast<unsigned int>(points->size()), true, nullptr));
}

// obstacles.Avoidance: each watched body's repulsion from each obstacle, U = gain/2 (d0/d - 1)^2 for
// d < d0 (the barrier profile with k = gain / d0^2), its force -U'(d) J_p^T n at the witness point p.
class Avoidance {
 public:
  explicit Avoidance(const AvoidanceSpec &spec) : spec_(spec) {
    request_.gjk_tolerance = GJK_TOLERANCE;
    for (const ShapeSpec &o : spec.obstacles) {
      obstacles_.push_back({make_shape(o), coal::Transform3s(o.rotation, o.position)});
      obstacle_bounds_.push_back({o.centre, o.bound});
    }
    for (const ShapeSpec &b : spec.bodies) {
      auto shape = make_shape(b);
      if (b.joint == 0) {  // the fixed base: its clearance once
        for (const auto &[obstacle, pose] : obstacles_)
          base_clearance_ = std::min(base_clearance_, distance(*shape, coal::Transform3s(b.rotation, b.position),
                                                                *obstacle, pose));
      } else {
        bodies_.push_back({shape, b.joint, pinocchio::SE3(b.rotation, b.position), b.centre, b.bound});
      }
    }
  }
  bool on() const { return !obstacles_.empty(); }
  int max_joint() const {
    int j = 0;
    for (const auto &b : bodies_) j = std::max(j, b.joint);
    return j;
  }
  // Adds -dU/dtheta of the watched bodies to tau; returns U [J]; ``clearance``: the smallest distance [m].
  // The broad phase of Avoidance.evaluate: pairs in the order of their bounding spheres' distance,
  // computed exactly while that bound is below d0 or below the smallest distance found so far.
  double apply(const Model &model, const Data &data, VectorXd &tau, double &clearance) {
    const double d0 = spec_.distance, k = spec_.gain / (d0 * d0);
    double U = 0, value, slope, moving = std::numeric_limits<double>::infinity();
    candidates_.clear();
    for (size_t b = 0; b < bodies_.size(); ++b) {
      const Vector3d centre = data.oMi[bodies_[b].joint].act(bodies_[b].centre);
      for (size_t o = 0; o < obstacles_.size(); ++o) {
        const auto &[other, other_bound] = obstacle_bounds_[o];
        candidates_.emplace_back((centre - other).norm() - bodies_[b].bound - other_bound, b, o);
      }
    }
    std::sort(candidates_.begin(), candidates_.end());
    for (const auto &[bound, b, o] : candidates_) {
      if (bound >= d0 && bound >= moving) break;
      const Body &body = bodies_[b];
      const pinocchio::SE3 pose = data.oMi[body.joint] * body.placement;
      const double d = distance(*body.shape, coal::Transform3s(pose.rotation(), pose.translation()),
                                *obstacles_[o].first, obstacles_[o].second);
      moving = std::min(moving, d);
      if (!barrier_profile(d, d0, k, value, slope)) continue;
      U += value;
      const Vector3d p = result_.nearest_points[0], n = -result_.normal;
      tau -= slope * (point_jacobian(model, data, body.joint, p).topRows<3>().transpose() * n);
    }
    clearance = std::min(base_clearance_, moving);
    return U;
  }

 private:
  struct Body {
    std::shared_ptr<coal::ShapeBase> shape;
    int joint;
    pinocchio::SE3 placement;
    Vector3d centre;  // of its bounding sphere, in the joint's frame
    double bound;
  };
  double distance(const coal::ShapeBase &a, const coal::Transform3s &pa, const coal::ShapeBase &b,
                  const coal::Transform3s &pb) {
    result_.clear();
    return coal::distance(&a, pa, &b, pb, request_, result_);
  }
  AvoidanceSpec spec_;
  std::vector<std::pair<std::shared_ptr<coal::ShapeBase>, coal::Transform3s>> obstacles_;
  std::vector<Body> bodies_;
  std::vector<std::pair<Vector3d, double>> obstacle_bounds_;  // bounding spheres (world)
  std::vector<std::tuple<double, size_t, size_t>> candidates_;  // (bound, body, obstacle)
  double base_clearance_ = std::numeric_limits<double>::infinity();
  coal::DistanceRequest request_;
  coal::DistanceResult result_;
};
#else
constexpr bool HAS_COAL = false;
class Avoidance {  // built without coal: obstacles are refused by name in native.py
 public:
  explicit Avoidance(const AvoidanceSpec &spec) {
    if (!spec.obstacles.empty()) throw std::invalid_argument("obstacles are not compiled (built without coal)");
  }
  bool on() const { return false; }
  int max_joint() const { return 0; }
  double apply(const Model &, const Data &, VectorXd &, double &clearance) {
    clearance = std::numeric_limits<double>::infinity();
    return 0;
  }
};
#endif

// |tau_j| <= effort_j and |tau_j - tau_j(previous step)| <= rate dt; counts the steps each acted on.
class Clamp {
 public:
  Clamp(const ClampSpec &spec, int nv) : spec_(spec), effort_steps_(nv, 0), rate_steps_(nv, 0) {
    if (spec.effort.size() != 0 && spec.effort.size() != nv) throw std::invalid_argument("effort has the wrong size");
  }
  bool on() const { return spec_.effort.size() != 0 || spec_.rate > 0; }
  void reset() {
    has_previous_ = has_reference_ = false;
    std::fill(effort_steps_.begin(), effort_steps_.end(), 0);
    std::fill(rate_steps_.begin(), rate_steps_.end(), 0);
  }
  // The torque the actuators give for the law's tau at a step of dt [s]; a new step moves the
  // reference of the rate limit, the stages of a step are clamped about their step's reference.
  void apply(VectorXd &tau, double dt, bool new_step) {
    if (new_step) reference_ = previous_, has_reference_ = has_previous_;
    for (int j = 0; j < tau.size(); ++j) {
      double value = tau[j];
      if (spec_.rate > 0 && has_reference_) {
        const double band = spec_.rate * dt;
        const double clipped = std::clamp(value, reference_[j] - band, reference_[j] + band);
        if (new_step && clipped != value) ++rate_steps_[j];
        value = clipped;
      }
      if (spec_.effort.size() != 0) {
        const double clipped = std::clamp(value, -spec_.effort[j], spec_.effort[j]);
        if (new_step && clipped != value) ++effort_steps_[j];
        value = clipped;
      }
      tau[j] = value;
    }
    if (new_step) previous_ = tau, has_previous_ = true;
  }
  py::tuple counts() const { return py::make_tuple(effort_steps_, rate_steps_); }

 private:
  ClampSpec spec_;
  VectorXd previous_, reference_;
  bool has_previous_ = false, has_reference_ = false;
  std::vector<long> effort_steps_, rate_steps_;
};

// ---------------------------------------------------------------------------------------------
// The multiplier lambda (multiplier.py)

class Multiplier {
 public:
  explicit Multiplier(const MultiplierSpec &spec) : spec_(spec) {}
  double s0() const { return spec_.s0; }
  // lambda = g(s), eq. (18), written so that no exponential overflows.
  double value(double s) const {
    if (s >= 0) return spec_.gmax / (1.0 + std::exp(-s));
    const double e = std::exp(s);
    return spec_.gmax * e / (1.0 + e);
  }
  // g'(s) = gmax e^-|s| / (1 + e^-|s|)^2 (= lambda (1 - lambda/gmax) without its cancellation).
  double slope(double s) const {
    const double e = std::exp(-std::abs(s));
    return spec_.gmax * e / ((1.0 + e) * (1.0 + e));
  }
  // ds/dt, eq. (19); s stops where g'(s) has underflowed.
  double rate(double s, double delta_norm, double q_value) const {
    if (spec_.alpha_times_gprime) return -spec_.alpha * delta_norm / q_value;
    const double g = slope(s);
    if (g <= 1e-300) return 0.0;
    return -spec_.alpha * delta_norm / (q_value * g);
  }

 private:
  MultiplierSpec spec_;
};

// ---------------------------------------------------------------------------------------------
// The closed loop

class Loop {
 public:
  explicit Loop(const LoopSpec &spec)
      : arms_(spec.arms),
        damping_(spec.damping),
        gravity_total_(spec.gravity_total),
        actual_(spec.actual),
        potential_(make_potential(spec.potential)),
        barrier_(spec.barrier),
        avoidance_(spec.avoidance),
        multiplier_(spec.multiplier),
        sim_(spec.sim) {
    int parent = 0;
    for (const JointSpec &joint : spec.joints) {
      const pinocchio::SE3 M(Matrix3d(joint.placement.topLeftCorner<3, 3>()),
                             Vector3d(joint.placement.topRightCorner<3, 1>()));
      const auto id = model_.addJoint(parent, make_joint(joint), M, "joint" + std::to_string(parent + 1));
      model_.inertias[id] = pinocchio::Inertia(joint.mass, joint.com, pinocchio::Symmetric3(joint.inertia));
      parent = static_cast<int>(id);
    }
    const int n = static_cast<int>(arms_.size());
    if (spec.armature.size() != model_.nv || damping_.size() != model_.nv ||
        (spec.potential.kind == PotentialKind::joint_displacement && spec.potential.q_start.size() != model_.nq))
      throw std::invalid_argument("armature, damping or q_start do not match the chain");
    if (actual_ < 0 || actual_ >= n) throw std::invalid_argument("actual arm out of range");
    auto check_point = [&](const PointSpec &p) {
      if (p.carrier < 1 || p.carrier >= model_.njoints) throw std::invalid_argument("carrier joint out of range");
      for (const int a : p.axes)
        if (a < 0 || a > 2) throw std::invalid_argument("axis out of range");
    };
    for (const PointSpec &arm : arms_) check_point(arm);
    check_point(spec.potential.point.carrier ? spec.potential.point : arms_[actual_]);
    task_specs_ = spec.tasks;
    for (const TaskSpec &task : spec.tasks) {
      check_point(task.point);
      if (task.arm < 0 || task.arm >= n) throw std::invalid_argument("task of an arm out of range");
      tasks_.push_back(make_task(task));
    }
    model_.armature = spec.armature;
    model_.gravity.linear(spec.gravity);
    data_ = Data(model_);
    for (size_t i = 0; i < spec.barrier.q_index.size(); ++i)
      if (spec.barrier.q_index[i] < 0 || spec.barrier.q_index[i] >= model_.nq || spec.barrier.v_index[i] < 0 ||
          spec.barrier.v_index[i] >= model_.nv)
        throw std::invalid_argument("barrier joint out of range");
    if (avoidance_.max_joint() >= model_.njoints) throw std::invalid_argument("a body's joint is out of range");
    clamp_ = std::make_unique<Clamp>(spec.clamp, model_.nv);
    wrench_.resize(model_.njoints, 6);
    positions_.resize(n, 3);
    targets_.setZero(n, 3);
    R_targets_.setConstant(n, 4, std::numeric_limits<double>::quiet_NaN());
    for (const auto &task : tasks_) task->target(targets_, R_targets_, 0.0);
    arm_damping_ = spec.arm_damping;
    if (arm_damping_.size() != arms_.size() || spec.feedforward.size() != arms_.size())
      throw std::invalid_argument("arm_damping and feedforward need one entry per arm");
    for (int a = 0; a < n; ++a) {
      if (arm_damping_[a].size() != model_.nv) throw std::invalid_argument("arm_damping does not match the chain");
      std::vector<int> own;
      bool moving = false;
      for (size_t i = 0; i < tasks_.size(); ++i)
        if (tasks_[i]->arm == a) own.push_back(static_cast<int>(i)), moving = moving || tasks_[i]->moving();
      if (moving && spec.feedforward[a]) feedforward_arms_.push_back({a, own});
    }
    R_err_.setConstant(n, std::numeric_limits<double>::quiet_NaN());
    arm_energy_.resize(n);
    gradient_.resize(model_.nv);
    s_ = multiplier_.s0();
    alive_.assign(n, 1);
  }

  int nq() const { return model_.nq; }
  int nv() const { return model_.nv; }
  long samples() const { return samples_; }
  // (H at the start, its largest single-step rise, the sum of its rises) over every step of the
  // last run [J], recorded or not.
  py::tuple rises() const { return py::make_tuple(H_start_, H_max_rise_, H_cumulative_rise_); }
  // H (11) of the step API's last step at (q, v) [J].
  double step_energy(const VectorXd &q, const VectorXd &v) {
    check_state(q, v);
    return energy(last_, pinocchio::computeKineticEnergy(model_, data_, q, v), step_lam_);
  }
  // Per joint, on how many steps the effort clamp and the rate limit acted (the last run or the
  // step API since its reset).
  py::tuple clamp_counts() const { return clamp_->counts(); }
  void reset_clamp() { clamp_->reset(); }

  // Forward dynamics alone (the self-check against pin.aba).
  VectorXd aba(const VectorXd &q, const VectorXd &v, const VectorXd &tau) {
    check_state(q, v);
    return pinocchio::aba(model_, data_, q, v, tau);
  }

  // The controller at (q, v) for multiplier lam, as Controller.evaluate.
  py::dict evaluate(const VectorXd &q, const VectorXd &v, double lam, double gravity_total, double t) {
    check_state(q, v);
    time_ = t;
    Eval out;
    control(q, v, lam, gravity_total, out, true);
    py::dict d;
    d["tau"] = out.tau;
    d["delta"] = out.delta;
    d["X"] = RowsX3(positions_);
    d["E"] = out.E;
    d["E_arms"] = VectorXd(arm_energy_);
    d["Q"] = out.Q;
    d["U"] = out.U;
    d["clearance"] = out.clearance;
    d["manipulability"] = out.manipulability;
    d["R_err"] = VectorXd(R_err_);
    d["X_target"] = RowsX3(targets_);
    d["R_target"] = Rows4(R_targets_);
    return d;
  }

  // A node's answer: tau|delta as raw float64 bytes for state = q|v as raw float64 bytes.
  py::bytes answer(py::bytes state, double lam, double gravity_total) {
    const std::string_view raw(state);
    const int nq = model_.nq, nv = model_.nv;
    if (raw.size() != sizeof(double) * (nq + nv)) throw std::invalid_argument("state has the wrong size");
    std::vector<double> buffer(nq + nv);
    std::memcpy(buffer.data(), raw.data(), raw.size());
    const VectorXd q = Eigen::Map<const VectorXd>(buffer.data(), nq);
    const VectorXd v = Eigen::Map<const VectorXd>(buffer.data() + nq, nv);
    Eval out;
    control(q, v, lam, gravity_total, out, false);
    std::string reply(2 * nv * sizeof(double), '\0');
    std::memcpy(reply.data(), out.tau.data(), nv * sizeof(double));
    std::memcpy(reply.data() + nv * sizeof(double), out.delta.data(), nv * sizeof(double));
    return py::bytes(reply);
  }

  // The step API (step.Controller): tau at (q, v, lambda(s)), then s advanced by dt with the
  // rate of the same state (eq. (19), explicit Euler). The evaluation is kept for X and record().
  VectorXd step(const VectorXd &q, const VectorXd &v, double dt) {
    check_state(q, v);
    step_lam_ = multiplier_.value(s_);
    time_ = step_at_ = step_time_;
    control(q, v, step_lam_, gravity_total_, last_, true);
    if (clamp_->on()) clamp_->apply(last_.tau, dt, true);
    step_dt_ = dt;
    step_time_ += dt;
    s_ += dt * multiplier_.rate(s_, last_.delta.norm(), last_.Q);
    step_X_ = positions_;
    return last_.tau;
  }
  // Tau at (q, v) with the lambda of the last step, nothing advanced (the stages of a plant's RK4).
  VectorXd torque(const VectorXd &q, const VectorXd &v) {
    check_state(q, v);
    Eval out;
    time_ = step_at_;
    control(q, v, step_lam_, gravity_total_, out, false);
    if (clamp_->on()) clamp_->apply(out.tau, step_dt_, false);
    return out.tau;
  }
  // The record (record.py's arrays) that record() writes into; kept alive here.
  void bind(py::dict rec) {
    bound_ = std::make_unique<Columns>(rec, static_cast<int>(arms_.size()), model_.nv, model_.nq);
    bound_rec_ = rec;
  }
  // Write the last step's sample into row ``row`` of the bound record, at state (q, v), time t.
  void record(long row, double t, const VectorXd &q, const VectorXd &v) {
    check_state(q, v);
    if (!bound_) throw std::invalid_argument("no record is bound");
    write_sample(*bound_, row, t, q, v, step_lam_, last_, pinocchio::computeKineticEnergy(model_, data_, q, v));
  }
  // A new fixed position target [m] of arm ``arm`` from the next step on.
  void set_target(int arm, const Vector3d &target) {
    if (arm < 0 || arm >= static_cast<int>(arms_.size())) throw std::out_of_range("arm out of range");
    for (auto &task : tasks_)
      if (task->arm == arm) task->set_target(target);
    refresh_targets();
  }
  // A new fixed target rotation (world) of arm ``arm`` from the next step on.
  void set_rotation_target(int arm, const Matrix3d &target) {
    if (arm < 0 || arm >= static_cast<int>(arms_.size())) throw std::out_of_range("arm out of range");
    for (auto &task : tasks_)
      if (task->arm == arm) task->set_rotation(target);
    refresh_targets();
  }
  // The spec's targets and paths again (the step API's reset).
  void reset_targets() {
    tasks_.clear();
    for (const TaskSpec &task : task_specs_) tasks_.push_back(make_task(task));
    refresh_targets();
  }
  double s() const { return s_; }
  void set_s(double s) { s_ = s; }
  double time() const { return step_time_; }
  void set_time(double t) { step_time_ = t; }
  double lam() const { return multiplier_.value(s_); }
  RowsX3 X() const { return step_X_; }

  // Whole simulation from (q0, v = 0, s0), as simulation._python_loop, into rec (record.py's
  // arrays). With ``torques`` (the subsystem nodes), tau and delta of each step come from
  // torques(step, t, q, v, lam) -> (tau, delta, alive) instead, and alive is recorded.
  // Returns (samples written, step at which the state became non-finite or -1); if torques
  // raises, the exception passes through and ``samples`` tells how many rows are written.
  std::pair<long, long> run(const VectorXd &q0, py::dict rec, py::object progress, long report_every,
                            py::object torques) {
    const int n = static_cast<int>(arms_.size()), m = model_.nv, nq = model_.nq;
    check_state(q0, VectorXd::Zero(m));
    const Columns columns(rec, n, m, nq);
    samples_ = 0;
    torques_ = torques;
    step_ = 0;
    alive_.assign(n, 1);
    clamp_->reset();
    const double dt = sim_.dt;

    VectorXd q = q0, v = VectorXd::Zero(m), q_next(nq);
    double s = multiplier_.s0();
    Eval out;
    time_ = 0;
    double lam = dynamics(q, v, s, out, true);
    long k = 0;
    // H (11) at every step, recorded or not: its largest single-step rise and the sum of its rises
    double kinetic = pinocchio::computeKineticEnergy(model_, data_, q, v);  // (12)
    double H = energy(out, kinetic, lam);                                   // (11) + U
    H_start_ = H, H_max_rise_ = 0, H_cumulative_rise_ = 0;
    auto record = [&](long row, double time) { write_sample(columns, row, time, q, v, lam, out, kinetic); };
    record(0, 0.0);
    for (long step = 1; step <= sim_.steps; ++step) {
      step_ = step;  // what the nodes are asked (the stages of RK4 are not run with nodes)
      switch (sim_.integrator) {
        case Integrator::semi_implicit_euler:  // integrators.semi_implicit_euler
          v += out.accel * dt;
          pinocchio::integrate(model_, q, v * dt, q_next);
          q = q_next;
          s += out.s_rate * dt;
          break;
        case Integrator::rk4:
          rk4_step(q, v, s, out, (step - 1) * dt, dt);
          break;
      }
      time_ = step * dt;
      if (!std::isfinite(v.squaredNorm() + q.squaredNorm() + s)) return {k + 1, step};
      const bool keep = step % sim_.record_every == 0 || step == sim_.steps;
      lam = dynamics(q, v, s, out, keep);
      kinetic = pinocchio::computeKineticEnergy(model_, data_, q, v);
      const double H_next = energy(out, kinetic, lam);
      H_max_rise_ = std::max(H_max_rise_, H_next - H);
      H_cumulative_rise_ += std::max(H_next - H, 0.0);
      H = H_next;
      if (keep) record(++k, step * dt);
      if (step % report_every == 0) {
        if (PyErr_CheckSignals() != 0) throw py::error_already_set();
        if (!progress.is_none()) progress(step * dt, sim_.duration);
      }
    }
    torques_ = py::none();
    return {k + 1, -1};
  }

 private:
  struct Eval {
    VectorXd tau, delta, accel;
    double E = 0, Q = 0, U = 0, manipulability = 0, s_rate = 0;
    double clearance = std::numeric_limits<double>::infinity();  // to the nearest obstacle [m]
  };

  // H of eq. (11) plus the barrier's U [J], V = kinetic (12).
  double energy(const Eval &out, double kinetic, double lam) const {
    return kinetic + out.E + static_cast<double>(arms_.size()) * lam * out.Q + out.U;
  }

  void refresh_targets() {
    for (const auto &task : tasks_) task->target(targets_, R_targets_, step_time_);
  }

  // The arrays of a record (record.py's FIELDS), checked: rec must hold exactly those this loop
  // writes, each C-contiguous with one row per sample.
  struct Columns {
    Columns(py::dict rec, int n, int m, int nq) {
      for (const std::string &key : RECORDED)
        if (!rec.contains(key)) throw std::invalid_argument("the record has no " + key);
      if (rec.size() != RECORDED.size()) throw std::invalid_argument("the record has arrays this loop does not write");
      capacity = py::array(rec["t"]).shape(0);
      py::object alive_rec = rec["alive"];
      if (!py::isinstance<py::array_t<bool, py::array::c_style>>(alive_rec) ||
          py::array(alive_rec).size() != capacity * n)
        throw std::invalid_argument("alive must be a C-contiguous bool array (T, n)");
      alive = alive_rec.cast<py::array_t<bool, py::array::c_style>>().mutable_data();
      t = column(rec, "t", 1), H = column(rec, "H", 1), V = column(rec, "V", 1), E = column(rec, "E", 1);
      lam = column(rec, "lam", 1), Q = column(rec, "Q", 1), U = column(rec, "U", 1);
      w = column(rec, "manipulability", 1), clearance = column(rec, "clearance", 1);
      q = column(rec, "q", nq), v = column(rec, "v", m), tau = column(rec, "tau", m);
      E_arms = column(rec, "E_arms", n), X = column(rec, "X", 3 * n), X_target = column(rec, "X_target", 3 * n);
      R_err = column(rec, "R_err", n), R_target = column(rec, "R_target", 4 * n);
    }
    long capacity = 0;
    bool *alive = nullptr;
    double *t, *H, *V, *E, *lam, *Q, *U, *w, *clearance, *q, *v, *tau, *E_arms, *X, *X_target, *R_err, *R_target;
  };

  // Sample ``row`` of the record: the state, what the law gave there (out, with the arms'
  // positions and energies of the same evaluation), V = ``kinetic`` (12) and H, eq. (11).
  void write_sample(const Columns &c, long row, double time, const VectorXd &q, const VectorXd &v, double lam,
                    const Eval &out, double kinetic) {
    const int n = static_cast<int>(arms_.size()), m = model_.nv, nq = model_.nq;
    if (row < 0 || row >= c.capacity) throw std::out_of_range("record arrays are too short");
    c.t[row] = time;
    Eigen::Map<VectorXd>(c.q + row * nq, nq) = q;
    Eigen::Map<VectorXd>(c.v + row * m, m) = v;
    Eigen::Map<VectorXd>(c.tau + row * m, m) = out.tau;
    Eigen::Map<VectorXd>(c.E_arms + row * n, n) = arm_energy_;
    Eigen::Map<RowsX3>(c.X + row * 3 * n, n, 3) = positions_;
    Eigen::Map<RowsX3>(c.X_target + row * 3 * n, n, 3) = targets_;
    Eigen::Map<VectorXd>(c.R_err + row * n, n) = R_err_;
    Eigen::Map<Rows4>(c.R_target + row * 4 * n, n, 4) = R_targets_;
    c.V[row] = kinetic;
    c.E[row] = out.E;
    c.lam[row] = lam;
    c.Q[row] = out.Q;
    c.U[row] = out.U;
    c.clearance[row] = out.clearance;
    c.w[row] = out.manipulability;
    c.H[row] = energy(out, kinetic, lam);  // (11) + U
    for (int i = 0; i < n; ++i) c.alive[row * n + i] = alive_[i] != 0;
    samples_ = row + 1;
  }

  // The writable float64 C-contiguous buffer rec[key] of shape (T, cols...), checked.
  static double *column(py::dict rec, const char *key, long cols) {
    py::object value = rec[key];
    if (!py::isinstance<py::array_t<double, py::array::c_style>>(value))
      throw std::invalid_argument(std::string(key) + " must be a C-contiguous float64 array");
    auto a = value.cast<py::array_t<double, py::array::c_style>>();
    if (a.ndim() < 1 || a.size() != a.shape(0) * cols || a.shape(0) != py::array(rec["t"]).shape(0))
      throw std::invalid_argument(std::string(key) + " has the wrong shape");
    return a.mutable_data();
  }

  void check_state(const VectorXd &q, const VectorXd &v) const {
    if (q.size() != model_.nq || v.size() != model_.nv) throw std::invalid_argument("q or v has the wrong size");
  }

  // Eqs. (8)-(10) and (13) for all arms at once: every task's world wrench, summed from the tip
  // down the chain, dotted with the world joint Jacobian's columns.
  void control(const VectorXd &q, const VectorXd &v, double lam, double gravity_total, Eval &out,
               bool manipulability_too) {
    const int n = static_cast<int>(arms_.size()), m = model_.nv;
    pinocchio::computeJointJacobians(model_, data_, q);
    for (int i = 0; i < n; ++i) positions_.row(i) = world_point(data_, arms_[i]).transpose();
    wrench_.setZero();
    arm_energy_.setZero();
    for (const auto &task : tasks_) {
      arm_energy_[task->arm] += task->apply(data_, positions_, wrench_, R_err_, time_);
      if (task->moving()) task->target(targets_, R_targets_, time_);
    }
    out.E = arm_energy_.sum();  // (13)
    for (int j = model_.njoints - 2; j >= 1; --j) wrench_.row(j) += wrench_.row(j + 1);
    out.delta.resize(m);
    for (int j = 1; j < model_.njoints; ++j) {
      const int iv = model_.idx_vs[j];
      out.delta[iv] = data_.J.col(iv).dot(wrench_.row(j).transpose());  // (10), summed
    }
    out.Q = potential_->evaluate(model_, data_, q, gradient_);
    if (manipulability_too) {  // of the actual arm, recorded
      const PointSpec &tip = arms_[actual_];
      const Vector3d p = positions_.row(actual_).transpose();
      out.manipulability = manipulability(rows(point_jacobian(model_, data_, tip.carrier, p), tip.axes));
    }
    const VectorXd &g = pinocchio::computeGeneralizedGravity(model_, data_, q);
    gravity_ = g;
    out.tau = out.delta - (n * lam * potential_->sign) * gradient_ - damping_.cwiseProduct(v) + gravity_total * g;  // (8), (9)
    out.U = 0;
    if (barrier_.on()) {  // each arm's share -(1/n) dU/dtheta, summed
      gradient_.setZero();
      out.U = barrier_.share() * barrier_.evaluate(q, gradient_);
      out.tau -= barrier_.share() * gradient_;
    }
    if (avoidance_.on()) out.U += avoidance_.apply(model_, data_, out.tau, out.clearance);  // -U'(d) J_p^T n
    for (const auto &[a, own] : feedforward_arms_) {  // -B^i (v - v*_i) = -B^i v + B^i v*_i
      int k = 0;
      for (const int i : own) k += tasks_[i]->size();
      MatrixXd J(k, m);
      VectorXd r(k);
      int row = 0;
      for (const int i : own) tasks_[i]->rows(model_, data_, positions_, time_, J, r, row), row += tasks_[i]->size();
      const MatrixXd gram = J * J.transpose() + FEEDFORWARD_DAMPING * FEEDFORWARD_DAMPING * MatrixXd::Identity(k, k);
      const VectorXd v_ref = J.transpose() * gram.ldlt().solve(r);
      out.tau += arm_damping_[a].cwiseProduct(v_ref);
    }
  }

  // Control law, ABA and the lambda dynamics at (q, v, s); returns lambda. The manipulability
  // is only recorded, so only computed where the sample is kept.
  // ``new_step``: the evaluation at a step's start (not an RK4 stage) moves the torque clamp on.
  double dynamics(const VectorXd &q, const VectorXd &v, double s, Eval &out, bool recorded = false,
                  bool new_step = true) {
    const double lam = multiplier_.value(s);
    control(q, v, lam, gravity_total_, out, recorded);
    if (!torques_.is_none()) {  // the nodes' sum replaces the in-process law
      const py::tuple answer = torques_(step_, step_ * sim_.dt, q, v, lam);
      out.tau = answer[0].cast<VectorXd>();
      out.delta = answer[1].cast<VectorXd>();
      const auto alive = answer[2].cast<py::array_t<bool, py::array::c_style | py::array::forcecast>>();
      if (out.tau.size() != model_.nv || out.delta.size() != model_.nv || alive.size() != static_cast<long>(alive_.size()))
        throw std::invalid_argument("torques returned arrays of the wrong size");
      for (size_t i = 0; i < alive_.size(); ++i) alive_[i] = alive.data()[i];
    }
    if (clamp_->on()) clamp_->apply(out.tau, sim_.dt, new_step);
    out.accel = pinocchio::aba(model_, data_, q, v, sim_.plant_gravity ? VectorXd(out.tau + gravity_) : out.tau);
    out.s_rate = multiplier_.rate(s, out.delta.norm(), out.Q);
    return lam;
  }

  // One classical RK4 step on (q, v, s), q moved on the joint manifold (integrators.rk4).
  void rk4_step(VectorXd &q, VectorXd &v, double &s, Eval &out, double t, double dt) {
    const VectorXd a1 = out.accel, v1 = v;
    const double r1 = out.s_rate;
    VectorXd q2(model_.nq), q3(model_.nq), q4(model_.nq), q_next(model_.nq);
    pinocchio::integrate(model_, q, v1 * dt / 2, q2);
    const VectorXd v2 = v + a1 * dt / 2;
    time_ = t + dt / 2;
    dynamics(q2, v2, s + r1 * dt / 2, out, false, false);
    const VectorXd a2 = out.accel;
    const double r2 = out.s_rate;
    pinocchio::integrate(model_, q, v2 * dt / 2, q3);
    const VectorXd v3 = v + a2 * dt / 2;
    dynamics(q3, v3, s + r2 * dt / 2, out, false, false);
    const VectorXd a3 = out.accel;
    const double r3 = out.s_rate;
    pinocchio::integrate(model_, q, v3 * dt, q4);
    const VectorXd v4 = v + a3 * dt;
    time_ = t + dt;
    dynamics(q4, v4, s + r3 * dt, out, false, false);
    const VectorXd a4 = out.accel;
    const double r4 = out.s_rate;
    pinocchio::integrate(model_, q, (v1 + 2 * v2 + 2 * v3 + v4) * dt / 6, q_next);
    q = q_next;
    v = v + (a1 + 2 * a2 + 2 * a3 + a4) * dt / 6;
    s = s + (r1 + 2 * r2 + 2 * r3 + r4) * dt / 6;
  }

  Model model_;
  Data data_;
  std::vector<PointSpec> arms_;
  std::vector<VectorXd> arm_damping_;
  std::vector<TaskSpec> task_specs_;  // as built (reset_targets)
  std::vector<std::pair<int, std::vector<int>>> feedforward_arms_;  // (arm, its tasks) of moving arms
  double time_ = 0;       // of the state being evaluated [s] (moving targets)
  double step_time_ = 0;  // the step API's clock [s]
  std::vector<std::unique_ptr<Task>> tasks_;
  VectorXd damping_;
  double gravity_total_;
  int actual_;
  std::unique_ptr<Potential> potential_;
  Barrier barrier_;
  Avoidance avoidance_;
  std::unique_ptr<Clamp> clamp_;
  Multiplier multiplier_;
  SimSpec sim_;
  Wrenches wrench_;
  RowsX3 positions_, targets_;
  Rows4 R_targets_;  // NaN rows: arms without an orientation task
  VectorXd R_err_;
  VectorXd arm_energy_, gradient_;
  py::object torques_ = py::none();  // of the run going on
  long step_ = 0, samples_ = 0;
  double H_start_ = 0, H_max_rise_ = 0, H_cumulative_rise_ = 0;  // of the last run [J]
  VectorXd gravity_;                 // g(theta) of the last evaluation
  double s_ = 0, step_lam_ = 0;      // the step API's multiplier state
  double step_at_ = 0;               // the time of its last step [s]
  double step_dt_ = 0;               // and its dt [s] (the clamp's rate band of its stages)
  Eval last_;                        // and its last evaluation
  RowsX3 step_X_;                    // the arms' positions at the last step
  std::unique_ptr<Columns> bound_;  // the record the step API writes
  py::dict bound_rec_;
  std::vector<char> alive_;
};

}  // namespace

PYBIND11_MODULE(_native, mod) {
  mod.doc() = "Compiled closed loop of virtual arms (see virtualarm_pin.native).";
  py::enum_<TaskKind>(mod, "TaskKind")
      .value("point", TaskKind::point)
      .value("orientation", TaskKind::orientation);
  py::enum_<PotentialKind>(mod, "PotentialKind")
      .value("none", PotentialKind::none)
      .value("joint_displacement", PotentialKind::joint_displacement)
      .value("manipulability", PotentialKind::manipulability);
  py::enum_<PathKind>(mod, "PathKind")
      .value("fixed", PathKind::fixed)
      .value("waypoints", PathKind::waypoints)
      .value("circle", PathKind::circle);
  py::enum_<Integrator>(mod, "Integrator")
      .value("semi_implicit_euler", Integrator::semi_implicit_euler)
      .value("rk4", Integrator::rk4);
  mod.attr("JOINTS") = JOINTS;
  mod.attr("RECORDED") = RECORDED;
  mod.attr("HAS_COAL") = HAS_COAL;
#ifndef VIRTUALARM_NO_COAL
  mod.attr("COAL_VERSION") = COAL_VERSION;  // the headers it was built with (libcoal is linked: must match)
#else
  mod.attr("COAL_VERSION") = "";
#endif

#define FIELD(Class, name) .def_readwrite(#name, &Class::name)
  py::class_<JointSpec>(mod, "JointSpec")
      .def(py::init<>()) FIELD(JointSpec, kind) FIELD(JointSpec, axis) FIELD(JointSpec, placement)
          FIELD(JointSpec, mass) FIELD(JointSpec, com) FIELD(JointSpec, inertia);
  py::class_<PointSpec>(mod, "PointSpec")
      .def(py::init<>()) FIELD(PointSpec, carrier) FIELD(PointSpec, local) FIELD(PointSpec, rotation)
          FIELD(PointSpec, axes);
  py::class_<TaskSpec>(mod, "TaskSpec")
      .def(py::init<>()) FIELD(TaskSpec, kind) FIELD(TaskSpec, arm) FIELD(TaskSpec, point) FIELD(TaskSpec, target)
          FIELD(TaskSpec, target_rotation) FIELD(TaskSpec, weight) FIELD(TaskSpec, path);
  py::class_<PathSpec>(mod, "PathSpec")
      .def(py::init<>()) FIELD(PathSpec, kind) FIELD(PathSpec, points) FIELD(PathSpec, times)
          FIELD(PathSpec, min_jerk) FIELD(PathSpec, center) FIELD(PathSpec, u) FIELD(PathSpec, w)
              FIELD(PathSpec, radius) FIELD(PathSpec, frequency) FIELD(PathSpec, start);
  py::class_<PotentialSpec>(mod, "PotentialSpec")
      .def(py::init<>()) FIELD(PotentialSpec, kind) FIELD(PotentialSpec, epsilon) FIELD(PotentialSpec, sign)
          FIELD(PotentialSpec, q_start) FIELD(PotentialSpec, point);
  py::class_<BarrierSpec>(mod, "BarrierSpec")
      .def(py::init<>()) FIELD(BarrierSpec, q_index) FIELD(BarrierSpec, v_index) FIELD(BarrierSpec, lower)
          FIELD(BarrierSpec, upper) FIELD(BarrierSpec, margin) FIELD(BarrierSpec, stiffness) FIELD(BarrierSpec, share);
  py::class_<ShapeSpec>(mod, "ShapeSpec")
      .def(py::init<>()) FIELD(ShapeSpec, shape) FIELD(ShapeSpec, dimensions) FIELD(ShapeSpec, vertices)
          FIELD(ShapeSpec, rotation) FIELD(ShapeSpec, position) FIELD(ShapeSpec, joint) FIELD(ShapeSpec, centre)
              FIELD(ShapeSpec, bound);
  py::class_<AvoidanceSpec>(mod, "AvoidanceSpec")
      .def(py::init<>()) FIELD(AvoidanceSpec, obstacles) FIELD(AvoidanceSpec, bodies) FIELD(AvoidanceSpec, distance)
          FIELD(AvoidanceSpec, gain);
  py::class_<ClampSpec>(mod, "ClampSpec").def(py::init<>()) FIELD(ClampSpec, effort) FIELD(ClampSpec, rate);
  py::class_<MultiplierSpec>(mod, "MultiplierSpec")
      .def(py::init<>()) FIELD(MultiplierSpec, gmax) FIELD(MultiplierSpec, s0) FIELD(MultiplierSpec, alpha)
          FIELD(MultiplierSpec, alpha_times_gprime);
  py::class_<SimSpec>(mod, "SimSpec")
      .def(py::init<>()) FIELD(SimSpec, integrator) FIELD(SimSpec, dt) FIELD(SimSpec, duration)
          FIELD(SimSpec, steps) FIELD(SimSpec, record_every) FIELD(SimSpec, plant_gravity);
  py::class_<LoopSpec>(mod, "LoopSpec")
      .def(py::init<>()) FIELD(LoopSpec, joints) FIELD(LoopSpec, armature) FIELD(LoopSpec, gravity)
          FIELD(LoopSpec, arms) FIELD(LoopSpec, tasks) FIELD(LoopSpec, damping) FIELD(LoopSpec, arm_damping)
              FIELD(LoopSpec, feedforward) FIELD(LoopSpec, gravity_total)
              FIELD(LoopSpec, actual) FIELD(LoopSpec, potential) FIELD(LoopSpec, barrier)
                  FIELD(LoopSpec, avoidance) FIELD(LoopSpec, clamp) FIELD(LoopSpec, multiplier) FIELD(LoopSpec, sim);
#undef FIELD

  py::class_<Loop>(mod, "Loop")
      .def(py::init<const LoopSpec &>(), py::arg("spec"))
      .def_property_readonly("nq", &Loop::nq)
      .def_property_readonly("nv", &Loop::nv)
      .def_property_readonly("samples", &Loop::samples)
      .def_property_readonly("rises", &Loop::rises)
      .def("step_energy", &Loop::step_energy)
      .def("aba", &Loop::aba)
      .def("evaluate", &Loop::evaluate, py::arg("q"), py::arg("v"), py::arg("lam"), py::arg("gravity_total"),
           py::arg("t") = 0.0)
      .def("answer", &Loop::answer)
      .def("run", &Loop::run)
      .def("step", &Loop::step)
      .def("bind", &Loop::bind)
      .def("record", &Loop::record)
      .def("torque", &Loop::torque)
      .def("set_target", &Loop::set_target)
      .def("set_rotation_target", &Loop::set_rotation_target)
      .def("reset_targets", &Loop::reset_targets)
      .def("clamp_counts", &Loop::clamp_counts)
      .def("reset_clamp", &Loop::reset_clamp)
      .def_property("s", &Loop::s, &Loop::set_s)
      .def_property("time", &Loop::time, &Loop::set_time)
      .def_property_readonly("lam", &Loop::lam)
      .def_property_readonly("X", &Loop::X);
}
