// Self-collision avoidance (law/self_collision.py): the repulsion of the self pairs the loop's arms watch.
#pragma once

#include <utility>

#include "obstacles.hpp"

namespace virtualarm {

struct SelfCollisionSpec {  // self_collision.py: the bodies of the loop's pairs, the pairs (none: off)
  std::vector<ShapeSpec> bodies;
  std::vector<std::pair<int, int>> pairs;  // indices into bodies
  double distance = 0.1, gain = 1;         // d0 [m], gain [J] (the obstacles')
};

#ifndef VIRTUALARM_NO_COAL
// self_collision.SelfCollision: each pair's U = gain/2 (d0/d - 1)^2 for d < d0 (the band profile, k =
// gain / d0^2) and its force -U'(d) (J_pa - J_pb)^T n, n the normal from b's witness point to a's.
// It records ``self_clearance``, its pairs' smallest distance [m].
class SelfCollision : public Term {
 public:
  static inline const std::vector<FieldSpec> FIELDS = {
      {"self_clearance", 1, false, std::numeric_limits<double>::infinity(), true}};

  SelfCollision(const SelfCollisionSpec &spec, Outputs &outputs)
      : spec_(spec), slot_(outputs.index("self_clearance")) {
    request_.gjk_tolerance = GJK_TOLERANCE;
    for (const ShapeSpec &b : spec.bodies)
      bodies_.push_back({make_shape(b), b.joint, pinocchio::SE3(b.rotation, b.position), b.centre, b.bound});
    for (const auto &[a, b] : spec.pairs)
      if (a < 0 || b < 0 || a >= static_cast<int>(bodies_.size()) || b >= static_cast<int>(bodies_.size()))
        throw std::invalid_argument("a self pair's body is out of range");
    centres_.resize(bodies_.size());
  }
  bool on() const { return !spec_.pairs.empty(); }
  void check(const Model &model, int) const override {
    for (const auto &b : bodies_)
      if (b.joint >= model.njoints) throw std::invalid_argument("a body's joint is out of range");
  }
  // Adds -dU/dtheta of the pairs and their U [J]; records their smallest distance [m]. The broad
  // phase of SelfCollision.evaluate: pairs in the order of their bounding spheres' distance,
  // computed exactly while that bound is below d0 or below the smallest distance found so far.
  void apply(const State &state, Forces &forces, Outputs &outputs) override {
    const Model &model = state.model;
    const Data &data = state.data;
    const double d0 = spec_.distance, k = spec_.gain / (d0 * d0);
    double U = 0, value, slope, smallest = std::numeric_limits<double>::infinity();
    for (size_t b = 0; b < bodies_.size(); ++b) centres_[b] = data.oMi[bodies_[b].joint].act(bodies_[b].centre);
    candidates_.clear();
    for (size_t p = 0; p < spec_.pairs.size(); ++p) {
      const auto &[a, b] = spec_.pairs[p];
      candidates_.emplace_back((centres_[a] - centres_[b]).norm() - bodies_[a].bound - bodies_[b].bound, p);
    }
    std::sort(candidates_.begin(), candidates_.end());
    for (const auto &[bound, p] : candidates_) {
      if (bound >= d0 && bound >= smallest) break;
      const Body &a = bodies_[spec_.pairs[p].first], &b = bodies_[spec_.pairs[p].second];
      const pinocchio::SE3 pa = data.oMi[a.joint] * a.placement, pb = data.oMi[b.joint] * b.placement;
      result_.clear();
      const double d = coal::distance(a.shape.get(), coal::Transform3s(pa.rotation(), pa.translation()), b.shape.get(),
                                      coal::Transform3s(pb.rotation(), pb.translation()), request_, result_);
      smallest = std::min(smallest, d);
      if (!band_profile(d, d0, k, value, slope)) continue;
      U += value;
      const Vector3d n = -result_.normal;  // coal's points from a to b
      const Vector3d wa = result_.nearest_points[0], wb = result_.nearest_points[1];
      forces.joint -= slope * (point_jacobian(model, data, a.joint, wa).topRows<3>().transpose() * n -
                               point_jacobian(model, data, b.joint, wb).topRows<3>().transpose() * n);
    }
    double &clearance = *outputs.row(slot_, 0);
    clearance = std::min(clearance, smallest);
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
  SelfCollisionSpec spec_;
  int slot_;
  std::vector<Body> bodies_;
  std::vector<Vector3d> centres_;                        // the bounding spheres' centres (world), this state
  std::vector<std::pair<double, size_t>> candidates_;  // (bound, pair)
  coal::DistanceRequest request_;
  coal::DistanceResult result_;
};
#else
class SelfCollision : public Term {  // built without coal: refused by name in virtualarm_pin.native
 public:
  static inline const std::vector<FieldSpec> FIELDS = {
      {"self_clearance", 1, false, std::numeric_limits<double>::infinity(), true}};

  SelfCollision(const SelfCollisionSpec &spec, Outputs &) {
    if (!spec.pairs.empty()) throw std::invalid_argument("self-collision avoidance is not compiled (built without coal)");
  }
  bool on() const { return false; }
  void apply(const State &, Forces &, Outputs &) override {}
};
#endif

// What virtualarm_pin.native fills in for the self pairs' terms (LoopSpec has it), and the term it makes.
struct SelfCollisionSpecs {
  SelfCollisionSpec self_collision;  // the pairs the arms watch (none: off)
};
inline const std::vector<const std::vector<FieldSpec> *> SELF_COLLISION_FIELDS = {&SelfCollision::FIELDS};
inline void make_self_collision_terms(const SelfCollisionSpecs &spec, Outputs &outputs,
                                      std::vector<std::unique_ptr<Term>> &terms) {
  auto term = std::make_unique<SelfCollision>(spec.self_collision, outputs);
  if (term->on()) terms.push_back(std::move(term));
}

}  // namespace virtualarm
