// The serial chain as the compiled loop rebuilds it (robot.py's reduced model), and the
// kinematic helpers every kind shares: world points, their Jacobians, the manipulability.
// Units: SI throughout (m, rad, kg, N, N m, s).
#pragma once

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

#include <Eigen/QR>
#include <Eigen/SVD>
#include <algorithm>
#include <cmath>
#include <limits>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

namespace virtualarm {

using Eigen::Matrix3d;
using Eigen::Matrix4d;
using Eigen::MatrixXd;
using Eigen::Vector3d;
using Eigen::VectorXd;

using RowsX3 = Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>;
using Wrenches = Eigen::Matrix<double, Eigen::Dynamic, 6, Eigen::RowMajor>;  // per joint, world frame
using Rows4 = Eigen::Matrix<double, Eigen::Dynamic, 4, Eigen::RowMajor>;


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

// Joint types of a chain, by Pinocchio's short name (robot.py's JOINT_KINDS must be among them).
const std::vector<std::string> JOINTS = {"RX",   "RY",   "RZ", "RevoluteUnaligned", "RUBX", "RUBY", "RUBZ",
                                         "RevoluteUnboundedUnaligned", "PX", "PY", "PZ", "PrismaticUnaligned"};

struct JointSpec {  // one joint: its type, axis, parent, placement in its parent, its body's inertia
  std::string kind;
  int parent = -1;  // its parent joint (0: the base; -1: the joint before it, a serial chain)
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

// Linear (rows 0-2) and angular (rows 3-5) world-aligned Jacobian of the world point p on joint c:
// the columns of the joints on its path to the base (its support), zero elsewhere.
MatrixXd point_jacobian(const Model &model, const Data &data, int c, const Vector3d &p) {
  MatrixXd J = MatrixXd::Zero(6, model.nv);
  for (const auto j : model.supports[c]) {
    if (j == 0) continue;
    for (int k = model.idx_vs[j]; k < model.idx_vs[j] + model.nvs[j]; ++k) {
      const Vector3d lin = data.J.col(k).head<3>(), ang = data.J.col(k).tail<3>();
      J.col(k).head<3>() = lin + ang.cross(p);
      J.col(k).tail<3>() = ang;
    }
  }
  return J;
}

// The classical linear acceleration and the angular acceleration (world axes) of the point at
// `local` on joint c, from forwardKinematics(q, v, a) in `data` (Pinocchio's
// getFrameClassicalAcceleration, LOCAL_WORLD_ALIGNED).
std::pair<Vector3d, Vector3d> point_acceleration(const Data &data, int c, const Vector3d &local) {
  const Vector3d w = data.v[c].angular(), velocity = data.v[c].linear() + w.cross(local);
  const Matrix3d &R = data.oMi[c].rotation();
  return {R * (data.a[c].linear() + data.a[c].angular().cross(local) + w.cross(velocity)), R * data.a[c].angular()};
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

}  // namespace virtualarm
