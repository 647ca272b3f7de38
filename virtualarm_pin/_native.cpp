// The closed loop of virtual arms in compiled code: the same law as controller.py and
// simulation.py (eqs. (8)-(13), (17)-(19)), on Pinocchio's header-only algorithms.
//
// The Python side (native.py) describes the reduced serial chain joint by joint, the arms and
// the potential; this module rebuilds the Pinocchio model from that description (no shared
// library of Pinocchio is linked, so no ABI has to match) and runs whole simulations, writing
// every recorded sample straight into the result's preallocated NumPy arrays.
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

#include <cmath>
#include <cstring>
#include <string_view>
#include <stdexcept>
#include <string>
#include <tuple>
#include <vector>

namespace py = pybind11;
using Eigen::Matrix3d;
using Eigen::MatrixXd;
using Eigen::Vector3d;
using Eigen::VectorXd;

using RowsX3 = Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>;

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

// One joint of the chain as native.py describes it.
using JointSpec = std::tuple<std::string, Vector3d, Eigen::Matrix4d, double, Vector3d, Matrix3d>;

JointModel make_joint(const std::string &kind, const Vector3d &axis) {
  if (kind == "RX") return Joints::JointModelRX();
  if (kind == "RY") return Joints::JointModelRY();
  if (kind == "RZ") return Joints::JointModelRZ();
  if (kind == "RevoluteUnaligned") return Joints::JointModelRevoluteUnaligned(axis);
  if (kind == "RUBX") return Joints::JointModelRUBX();
  if (kind == "RUBY") return Joints::JointModelRUBY();
  if (kind == "RUBZ") return Joints::JointModelRUBZ();
  if (kind == "RevoluteUnboundedUnaligned") return Joints::JointModelRevoluteUnboundedUnaligned(axis);
  if (kind == "PX") return Joints::JointModelPX();
  if (kind == "PY") return Joints::JointModelPY();
  if (kind == "PZ") return Joints::JointModelPZ();
  if (kind == "PrismaticUnaligned") return Joints::JointModelPrismaticUnaligned(axis);
  throw std::invalid_argument("unsupported joint type " + kind);
}

inline Vector3d cross(const Vector3d &a, const Vector3d &b) { return a.cross(b); }

// det(A A^T) in closed form for 1 to 3 rows, as potentials.gram_det.
double gram_det(const MatrixXd &gram) {
  const auto l = gram.rows();
  if (l == 1) return gram(0, 0);
  if (l == 2) return gram(0, 0) * gram(1, 1) - gram(0, 1) * gram(1, 0);
  const double a = gram(0, 0), b = gram(0, 1), c = gram(0, 2), d = gram(1, 0), e = gram(1, 1),
               f = gram(1, 2), g = gram(2, 0), h = gram(2, 1), i = gram(2, 2);
  return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g);
}

// The whole closed loop of one system (or of one subsystem, for a node). potential_kind:
// 0 = Q1 (none), 1 = Q2 (joint displacement from q_start), 2 = Q3 (manipulability of the point
// potential_local on joint potential_carrier over potential_axes); sign = -1 maximises.
class Loop {
 public:
  Loop(const std::vector<JointSpec> &joints, const VectorXd &armature, const Vector3d &gravity,
       const std::vector<int> &carriers, const RowsX3 &local, const RowsX3 &targets, const RowsX3 &weights,
       const VectorXd &damping, double gravity_total, int potential_kind, double epsilon, double sign,
       const VectorXd &q_start, int potential_carrier, const Vector3d &potential_local,
       const std::vector<int> &potential_axes, int actual, const std::vector<int> &actual_axes, double gmax,
       double alpha, bool alpha_times_gprime)
      : carriers_(carriers),
        local_(local),
        targets_(targets),
        weights_(weights),
        damping_(damping),
        gravity_total_(gravity_total),
        potential_kind_(potential_kind),
        epsilon_(epsilon),
        sign_(sign),
        q_start_(q_start),
        potential_carrier_(potential_carrier),
        potential_local_(potential_local),
        potential_axes_(potential_axes),
        actual_(actual),
        actual_axes_(actual_axes),
        gmax_(gmax),
        alpha_(alpha),
        alpha_times_gprime_(alpha_times_gprime) {
    int parent = 0;
    for (const auto &[kind, axis, placement, mass, com, inertia] : joints) {
      const pinocchio::SE3 M(Matrix3d(placement.topLeftCorner<3, 3>()), Vector3d(placement.topRightCorner<3, 1>()));
      const auto id = model_.addJoint(parent, make_joint(kind, axis), M, "joint" + std::to_string(parent + 1));
      model_.inertias[id] = pinocchio::Inertia(mass, com, pinocchio::Symmetric3(inertia));
      parent = static_cast<int>(id);
    }
    const int n = static_cast<int>(carriers_.size());
    if (armature.size() != model_.nv || damping_.size() != model_.nv || q_start_.size() != model_.nq)
      throw std::invalid_argument("armature, damping or q_start do not match the chain");
    if (local_.rows() != n || targets_.rows() != n || weights_.rows() != n)
      throw std::invalid_argument("local, targets and weights need one row per arm");
    if (actual_ < 0 || actual_ >= n) throw std::invalid_argument("actual arm out of range");
    for (const int c : carriers_)
      if (c < 1 || c >= model_.njoints) throw std::invalid_argument("carrier joint out of range");
    model_.armature = armature;
    model_.gravity.linear(gravity);
    data_ = Data(model_);
    wrench_.resize(model_.njoints, 6);
    positions_.resize(n, 3);
    arm_energy_.resize(n);
  }

  int nq() const { return model_.nq; }
  int nv() const { return model_.nv; }
  long samples() const { return samples_; }

  // Forward dynamics alone (the self-check against pin.aba).
  VectorXd aba(const VectorXd &q, const VectorXd &v, const VectorXd &tau) {
    return pinocchio::aba(model_, data_, q, v, tau);
  }

  // The controller at (q, v) for multiplier lam, as Controller.evaluate.
  py::tuple evaluate(const VectorXd &q, const VectorXd &v, double lam, double gravity_total) {
    check_state(q, v);
    Eval out;
    control(q, v, lam, gravity_total, out);
    return py::make_tuple(out.tau, out.delta, RowsX3(positions_), out.E, VectorXd(arm_energy_), out.Q,
                          out.manipulability);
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

  // Whole simulation from (q0, v = 0, s0), as simulation.simulate; rows of the record arrays.
  // With ``torques`` (the subsystem nodes), tau and delta of each step come from
  // torques(step, t, q, v, lam) -> (tau, delta, alive) instead, and alive is recorded.
  // Returns (samples written, step at which the state became non-finite or -1); if torques
  // raises, the exception passes through and ``samples`` tells how many rows are written.
  std::pair<int, long> run(const VectorXd &q0, double s0, long steps, double dt, bool rk4, long record_every,
                           py::dict rec, py::object progress, long report_every, double duration,
                           py::object torques) {
    const int n = static_cast<int>(carriers_.size()), m = model_.nv;
    check_state(q0, VectorXd::Zero(m));
    samples_ = 0;
    torques_ = torques;
    dt_ = dt;
    step_ = 0;
    alive_.assign(n, 1);
    py::object alive_rec = rec["alive"];
    if (!py::isinstance<py::array_t<bool, py::array::c_style>>(alive_rec) || py::array(alive_rec).size() != capacity_of(rec) * n)
      throw std::invalid_argument("alive must be a C-contiguous bool array (T, n)");
    auto alive_array = alive_rec.cast<py::array_t<bool, py::array::c_style>>();  // rec's own array
    bool *alive = alive_array.mutable_data();
    double *t = column(rec, "t", 1), *H = column(rec, "H", 1), *V = column(rec, "V", 1), *E = column(rec, "E", 1),
           *lam_rec = column(rec, "lam", 1), *Q = column(rec, "Q", 1), *w = column(rec, "manipulability", 1),
           *q_rec = column(rec, "q", m), *v_rec = column(rec, "v", m), *tau_rec = column(rec, "tau", m),
           *E_arms = column(rec, "E_arms", n), *X = column(rec, "X", 3 * n);
    const long capacity = capacity_of(rec);

    VectorXd q = q0, v = VectorXd::Zero(m), q_next(model_.nq);
    double s = s0;
    Eval out;
    double lam = dynamics(q, v, s, out, true);
    long k = 0;
    auto record = [&](long row, double time) {
      if (row >= capacity) throw std::out_of_range("record arrays are too short");
      const double kinetic = pinocchio::computeKineticEnergy(model_, data_, q, v);  // (12)
      t[row] = time;
      store_angles(q, q_rec + row * m);
      Eigen::Map<VectorXd>(v_rec + row * m, m) = v;
      Eigen::Map<VectorXd>(tau_rec + row * m, m) = out.tau;
      Eigen::Map<VectorXd>(E_arms + row * n, n) = arm_energy_;
      Eigen::Map<RowsX3>(X + row * 3 * n, n, 3) = positions_;
      V[row] = kinetic;
      E[row] = out.E;
      lam_rec[row] = lam;
      Q[row] = out.Q;
      w[row] = out.manipulability;
      H[row] = kinetic + out.E + n * lam * out.Q;  // (11)
      for (int i = 0; i < n; ++i) alive[row * n + i] = alive_[i] != 0;
      samples_ = row + 1;
    };
    record(0, 0.0);
    for (long step = 1; step <= steps; ++step) {
      if (!rk4) {  // semi-implicit Euler
        v += out.accel * dt;
        pinocchio::integrate(model_, q, v * dt, q_next);
        q = q_next;
        s += out.s_rate * dt;
      } else {
        rk4_step(q, v, s, out, dt);
      }
      if (!std::isfinite(v.squaredNorm() + q.squaredNorm() + s)) return {static_cast<int>(k + 1), step};
      step_ = step;
      const bool keep = step % record_every == 0 || step == steps;
      lam = dynamics(q, v, s, out, keep);
      if (keep) record(++k, step * dt);
      if (step % report_every == 0) {
        if (PyErr_CheckSignals() != 0) throw py::error_already_set();
        if (!progress.is_none()) progress(step * dt, duration);
      }
    }
    torques_ = py::none();
    return {static_cast<int>(k + 1), -1};
  }

 private:
  struct Eval {
    VectorXd tau, delta, accel;
    double E = 0, Q = 0, manipulability = 0, s_rate = 0;
  };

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

  static long capacity_of(py::dict rec) { return py::array(rec["t"]).shape(0); }

  void check_state(const VectorXd &q, const VectorXd &v) const {
    if (q.size() != model_.nq || v.size() != model_.nv) throw std::invalid_argument("q or v has the wrong size");
  }

  // One angle per joint: atan2(sin, cos) for a continuous joint, as Robot.to_angles.
  void store_angles(const VectorXd &q, double *out) const {
    for (int j = 1; j < model_.njoints; ++j) {
      const int iq = model_.idx_qs[j];
      out[j - 1] = model_.nqs[j] == 2 ? std::atan2(q[iq + 1], q[iq]) : q[iq];
    }
  }

  // lambda = g(s), eq. (18), written so that no exponential overflows.
  double lambda(double s) const {
    if (s >= 0) return gmax_ / (1.0 + std::exp(-s));
    const double e = std::exp(s);
    return gmax_ * e / (1.0 + e);
  }

  // ds/dt, eq. (19); s stops where g'(s) has underflowed.
  double s_rate(double s, double delta_norm, double q_value) const {
    if (alpha_times_gprime_) return -alpha_ * delta_norm / q_value;
    const double lam = lambda(s), slope = lam * (1.0 - lam / gmax_);
    if (slope <= 1e-300) return 0.0;
    return -alpha_ * delta_norm / (q_value * slope);
  }

  // Linear (rows 0-2) and angular (rows 3-5) world-aligned Jacobian of a point on joint c.
  MatrixXd point_jacobian(int c, const Vector3d &p) const {
    const int m = model_.nv, cols = model_.idx_vs[c] + model_.nvs[c];
    MatrixXd J = MatrixXd::Zero(6, m);
    for (int k = 0; k < cols; ++k) {
      const Vector3d lin = data_.J.col(k).head<3>(), ang = data_.J.col(k).tail<3>();
      J.col(k).head<3>() = lin + cross(ang, p);
      J.col(k).tail<3>() = ang;
    }
    return J;
  }

  static MatrixXd rows(const MatrixXd &J, const std::vector<int> &axes) {
    MatrixXd out(axes.size(), J.cols());
    for (size_t a = 0; a < axes.size(); ++a) out.row(a) = J.row(axes[a]);
    return out;
  }

  // Q and dQ/dtheta of the potential (potentials.py), from the kinematics in data_.
  double potential(const VectorXd &q, VectorXd &gradient) {
    gradient.setZero(model_.nv);
    if (potential_kind_ == 0) return epsilon_;
    if (potential_kind_ == 1) {  // Q2
      VectorXd d(model_.nv);
      pinocchio::difference(model_, q, q_start_, d);
      gradient = -d;
      return 0.5 * d.squaredNorm() + epsilon_;
    }
    // Q3 = sqrt(det(J J^T)) + epsilon, gradient through the point Hessian
    // dJ_k/dtheta_j = omega_min(j,k) x v_max(j,k)
    const Vector3d p = data_.oMi[potential_carrier_].act(potential_local_);
    const MatrixXd full = point_jacobian(potential_carrier_, p), J = rows(full, potential_axes_);
    const MatrixXd gram = J * J.transpose();
    const double det = gram_det(gram);
    if (det <= 1e-24) return epsilon_ + (det > 0 ? std::sqrt(det) : 0.0);
    const double w = std::sqrt(det);
    const MatrixXd weights = gram.partialPivLu().solve(J);  // (J J^T)^-1 J
    const int m = model_.nv, l = static_cast<int>(potential_axes_.size());
    for (int j = 0; j < m; ++j) {
      double sum = 0;
      for (int k = 0; k < m; ++k) {
        const int lo = std::min(j, k), hi = std::max(j, k);
        const Vector3d h = cross(full.col(lo).tail<3>(), full.col(hi).head<3>());
        for (int a = 0; a < l; ++a) sum += weights(a, k) * h[potential_axes_[a]];
      }
      gradient[j] = w * sum;
    }
    return w + epsilon_;
  }

  // Eqs. (8)-(10) and (13) for all arms at once: each point force f_i = W^i (X*_i - X_i) as a
  // world wrench (f_i, p_i x f_i), summed from the tip down the chain, dotted with the
  // world joint Jacobian columns.
  void control(const VectorXd &q, const VectorXd &v, double lam, double gravity_total, Eval &out,
               bool manipulability = true) {
    const int n = static_cast<int>(carriers_.size()), m = model_.nv;
    pinocchio::computeJointJacobians(model_, data_, q);
    wrench_.setZero();
    out.E = 0;
    for (int i = 0; i < n; ++i) {
      const Vector3d p = data_.oMi[carriers_[i]].act(Vector3d(local_.row(i).transpose()));
      const Vector3d error = targets_.row(i).transpose() - p;
      const Vector3d f = weights_.row(i).transpose().cwiseProduct(error);
      positions_.row(i) = p.transpose();
      arm_energy_[i] = 0.5 * error.dot(f);  // (13), per arm
      out.E += arm_energy_[i];
      wrench_.row(carriers_[i]).head<3>() += f.transpose();
      wrench_.row(carriers_[i]).tail<3>() += cross(p, f).transpose();
    }
    for (int j = model_.njoints - 2; j >= 1; --j) wrench_.row(j) += wrench_.row(j + 1);
    out.delta.resize(m);
    for (int j = 1; j < model_.njoints; ++j) {
      const int iv = model_.idx_vs[j];
      out.delta[iv] = data_.J.col(iv).dot(wrench_.row(j).transpose());  // (10), summed
    }
    VectorXd gradient;
    out.Q = potential(q, gradient);
    if (manipulability) {  // of the actual arm, recorded
      const Vector3d tip = positions_.row(actual_).transpose();
      const MatrixXd J = rows(point_jacobian(carriers_[actual_], tip), actual_axes_);
      const double det = gram_det(J * J.transpose());
      out.manipulability = det > 0.0 ? std::sqrt(det) : 0.0;
    }
    const VectorXd &g = pinocchio::computeGeneralizedGravity(model_, data_, q);
    out.tau = out.delta - (n * lam * sign_) * gradient - damping_.cwiseProduct(v) + gravity_total * g;  // (8), (9)
  }

  // Control law, ABA and the lambda dynamics at (q, v, s); returns lambda. The manipulability
  // is only recorded, so only computed where the sample is kept.
  double dynamics(const VectorXd &q, const VectorXd &v, double s, Eval &out, bool recorded = false) {
    const double lam = lambda(s);
    control(q, v, lam, gravity_total_, out, recorded);
    if (!torques_.is_none()) {  // the nodes' sum replaces the in-process law
      const py::tuple answer = torques_(step_, step_ * dt_, q, v, lam);
      out.tau = answer[0].cast<VectorXd>();
      out.delta = answer[1].cast<VectorXd>();
      const auto alive = answer[2].cast<py::array_t<bool, py::array::c_style | py::array::forcecast>>();
      if (out.tau.size() != model_.nv || out.delta.size() != model_.nv || alive.size() != alive_.size())
        throw std::invalid_argument("torques returned arrays of the wrong size");
      for (size_t i = 0; i < alive_.size(); ++i) alive_[i] = alive.data()[i];
    }
    out.accel = pinocchio::aba(model_, data_, q, v, out.tau);
    out.s_rate = s_rate(s, out.delta.norm(), out.Q);
    return lam;
  }

  // One classical RK4 step on (q, v, s), q moved on the joint manifold (simulation._rk4).
  void rk4_step(VectorXd &q, VectorXd &v, double &s, Eval &out, double dt) {
    const VectorXd a1 = out.accel, v1 = v;
    const double r1 = out.s_rate;
    VectorXd q2(model_.nq), q3(model_.nq), q4(model_.nq), q_next(model_.nq);
    pinocchio::integrate(model_, q, v1 * dt / 2, q2);
    const VectorXd v2 = v + a1 * dt / 2;
    dynamics(q2, v2, s + r1 * dt / 2, out);
    const VectorXd a2 = out.accel;
    const double r2 = out.s_rate;
    pinocchio::integrate(model_, q, v2 * dt / 2, q3);
    const VectorXd v3 = v + a2 * dt / 2;
    dynamics(q3, v3, s + r2 * dt / 2, out);
    const VectorXd a3 = out.accel;
    const double r3 = out.s_rate;
    pinocchio::integrate(model_, q, v3 * dt, q4);
    const VectorXd v4 = v + a3 * dt;
    dynamics(q4, v4, s + r3 * dt, out);
    const VectorXd a4 = out.accel;
    const double r4 = out.s_rate;
    pinocchio::integrate(model_, q, (v1 + 2 * v2 + 2 * v3 + v4) * dt / 6, q_next);
    q = q_next;
    v = v + (a1 + 2 * a2 + 2 * a3 + a4) * dt / 6;
    s = s + (r1 + 2 * r2 + 2 * r3 + r4) * dt / 6;
  }

  Model model_;
  Data data_;
  std::vector<int> carriers_;
  RowsX3 local_, targets_, weights_;
  VectorXd damping_;
  double gravity_total_;
  int potential_kind_;
  double epsilon_, sign_;
  VectorXd q_start_;
  int potential_carrier_;
  Vector3d potential_local_;
  std::vector<int> potential_axes_;
  int actual_;
  std::vector<int> actual_axes_;
  double gmax_, alpha_;
  bool alpha_times_gprime_;
  Eigen::Matrix<double, Eigen::Dynamic, 6, Eigen::RowMajor> wrench_;  // per joint, world frame
  RowsX3 positions_;
  VectorXd arm_energy_;
  py::object torques_ = py::none();  // of the run going on
  double dt_ = 0;
  long step_ = 0, samples_ = 0;
  std::vector<char> alive_;
};

}  // namespace

PYBIND11_MODULE(_native, mod) {
  mod.doc() = "Compiled closed loop of virtual arms (see virtualarm_pin.native).";
  py::class_<Loop>(mod, "Loop")
      .def(py::init<const std::vector<JointSpec> &, const VectorXd &, const Vector3d &, const std::vector<int> &,
                    const RowsX3 &, const RowsX3 &, const RowsX3 &, const VectorXd &, double, int, double, double,
                    const VectorXd &, int, const Vector3d &, const std::vector<int> &, int,
                    const std::vector<int> &, double, double, bool>())
      .def_property_readonly("nq", &Loop::nq)
      .def_property_readonly("nv", &Loop::nv)
      .def_property_readonly("samples", &Loop::samples)
      .def("aba", &Loop::aba)
      .def("evaluate", &Loop::evaluate)
      .def("answer", &Loop::answer)
      .def("run", &Loop::run);
}
