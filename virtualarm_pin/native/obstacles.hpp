// Obstacles (law/obstacles.py): the repulsion of the watched bodies, on coal's distances.
#pragma once

#ifndef VIRTUALARM_NO_COAL  // obstacles: coal, the collision library that comes with Pinocchio (linked)
#include <coal/distance.h>
#include <coal/shape/convex.h>
#include <coal/shape/geometric_shapes.h>
#endif

#include <memory>
#include <tuple>

#include "limits.hpp"
#include "paths.hpp"

namespace virtualarm {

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
  std::vector<PathSpec> paths;  // per obstacle: the path of its centre (kind fixed: static)
  double distance = 0.1, gain = 1;  // d0 [m], gain [J]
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
// d < d0 (the joint limits' band profile with k = gain / d0^2), its force -U'(d) J_p^T n at the witness point p.
// It records ``clearance``, the smallest distance of its bodies and the fixed base's [m].
class Avoidance : public Term {
 public:
  static inline const std::vector<FieldSpec> FIELDS = {
      {"clearance", 1, false, std::numeric_limits<double>::infinity(), true}};

  Avoidance(const AvoidanceSpec &spec, Outputs &outputs) : spec_(spec), slot_(outputs.index("clearance")) {
    request_.gjk_tolerance = GJK_TOLERANCE;
    for (const ShapeSpec &o : spec.obstacles) obstacles_.push_back({make_shape(o), {}});
    for (const ShapeSpec &b : spec.bodies) {
      auto shape = make_shape(b);
      if (b.joint == 0) {  // the fixed base: its clearance once for each placement of the obstacles
        base_.push_back({shape, coal::Transform3s(b.rotation, b.position)});
      } else {
        bodies_.push_back({shape, b.joint, pinocchio::SE3(b.rotation, b.position), b.centre, b.bound});
      }
    }
    for (size_t o = 0; o < spec.paths.size(); ++o)
      if (spec.paths[o].kind != PathKind::fixed) paths_.push_back({static_cast<int>(o), TargetPath(spec.paths[o])});
    reset();
  }
  // The spec's placements of the obstacles.
  void reset() override {
    time_ = std::numeric_limits<double>::quiet_NaN();  // those on paths placed at the next state's t
    obstacle_bounds_.clear();
    for (size_t o = 0; o < spec_.obstacles.size(); ++o) {
      const ShapeSpec &s = spec_.obstacles[o];
      obstacles_[o].second = coal::Transform3s(s.rotation, s.position);
      obstacle_bounds_.push_back({s.centre, s.bound});
    }
    place_base();
  }
  // Obstacle ``index`` at (rotation, position) [m] in the world (its bounding sphere moved with it).
  void move_obstacle(int index, const Matrix3d &rotation, const Vector3d &position) override {
    if (index < 0 || index >= static_cast<int>(obstacles_.size())) throw std::out_of_range("obstacle out of range");
    const ShapeSpec &s = spec_.obstacles[index];
    const Vector3d local = s.rotation.transpose() * (s.centre - s.position);  // the sphere's centre in its frame
    obstacles_[index].second = coal::Transform3s(rotation, position);
    obstacle_bounds_[index] = {rotation * local + position, s.bound};
    place_base();
  }
  bool on() const { return !obstacles_.empty(); }
  void check(const Model &model, int) const override {
    for (const auto &b : bodies_)
      if (b.joint >= model.njoints) throw std::invalid_argument("a body's joint is out of range");
  }
  // Adds -dU/dtheta of the watched bodies and their U [J]; records the smallest distance [m].
  // The broad phase of Avoidance.evaluate: pairs in the order of their bounding spheres' distance,
  // computed exactly while that bound is below d0 or below the smallest distance found so far.
  void apply(const State &state, Forces &forces, Outputs &outputs) override {
    const Model &model = state.model;
    const Data &data = state.data;
    VectorXd &tau = forces.joint;
    if (!paths_.empty() && state.t != time_) {  // the obstacles on paths where they are at t (Avoidance.at)
      Vector3d x, rate;
      for (const auto &[index, path] : paths_) {
        path.position(state.t, x, rate);
        move_obstacle(index, spec_.obstacles[index].rotation, x);
      }
      time_ = state.t;
    }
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
      if (!band_profile(d, d0, k, value, slope)) continue;
      U += value;
      const Vector3d p = result_.nearest_points[0], n = -result_.normal;
      tau -= slope * (point_jacobian(model, data, body.joint, p).topRows<3>().transpose() * n);
    }
    double &clearance = *outputs.row(slot_, 0);
    clearance = std::min(clearance, std::min(base_clearance_, moving));
    forces.U += U;
  }

 private:
  struct Body {
    std::shared_ptr<coal::ShapeBase> shape;
    int joint;
    pinocchio::SE3 placement;
    Vector3d centre;  // of its bounding sphere, in the joint's frame
    double bound;
  };
  void place_base() {  // the fixed base's smallest distance to the obstacles where they are
    base_clearance_ = std::numeric_limits<double>::infinity();
    for (const auto &[shape, pose] : base_)
      for (const auto &[obstacle, where] : obstacles_)
        base_clearance_ = std::min(base_clearance_, distance(*shape, pose, *obstacle, where));
  }
  double distance(const coal::ShapeBase &a, const coal::Transform3s &pa, const coal::ShapeBase &b,
                  const coal::Transform3s &pb) {
    result_.clear();
    return coal::distance(&a, pa, &b, pb, request_, result_);
  }
  AvoidanceSpec spec_;
  int slot_;
  std::vector<std::pair<std::shared_ptr<coal::ShapeBase>, coal::Transform3s>> obstacles_;
  std::vector<Body> bodies_;
  std::vector<std::pair<std::shared_ptr<coal::ShapeBase>, coal::Transform3s>> base_;  // the fixed base's bodies
  std::vector<std::pair<Vector3d, double>> obstacle_bounds_;  // bounding spheres (world)
  std::vector<std::pair<int, TargetPath>> paths_;               // the obstacles on paths
  double time_ = std::numeric_limits<double>::quiet_NaN();      // where they are
  std::vector<std::tuple<double, size_t, size_t>> candidates_;  // (bound, body, obstacle)
  double base_clearance_ = std::numeric_limits<double>::infinity();
  coal::DistanceRequest request_;
  coal::DistanceResult result_;
};
#else
constexpr bool HAS_COAL = false;
class Avoidance : public Term {  // built without coal: obstacles are refused by name in virtualarm_pin.native
 public:
  static inline const std::vector<FieldSpec> FIELDS = {
      {"clearance", 1, false, std::numeric_limits<double>::infinity(), true}};

  Avoidance(const AvoidanceSpec &spec, Outputs &) {
    if (!spec.obstacles.empty()) throw std::invalid_argument("obstacles are not compiled (built without coal)");
  }
  bool on() const { return false; }
  void apply(const State &, Forces &, Outputs &) override {}
};
#endif

// What virtualarm_pin.native fills in for the obstacles' terms (LoopSpec has it), and the terms it makes.
struct ObstacleSpecs {
  AvoidanceSpec avoidance;  // the bodies the arms watch (nothing to avoid: off)
};
inline const std::vector<const std::vector<FieldSpec> *> OBSTACLE_FIELDS = {&Avoidance::FIELDS};
inline void make_obstacle_terms(const ObstacleSpecs &spec, Outputs &outputs, std::vector<std::unique_ptr<Term>> &terms) {
  auto avoidance = std::make_unique<Avoidance>(spec.avoidance, outputs);
  if (avoidance->on()) terms.push_back(std::move(avoidance));
}

}  // namespace virtualarm
