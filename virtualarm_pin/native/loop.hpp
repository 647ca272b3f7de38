// The closed loop (sim/simulation.py's, law/subsystem.py's sum): eqs. (8)-(13), (17)-(19) for
// all arms at once, ABA, the integrators, the record. It never sees a Python type: the bindings
// (bindings.cpp) convert.
#pragma once

#include <functional>
#include <tuple>
#include <utility>

#include "brake.hpp"
#include "loop_spec.hpp"
#include "tank.hpp"

namespace virtualarm {

class Loop {
 public:
  explicit Loop(const LoopSpec &spec)
      : arms_(spec.arms), gravity_total_(spec.gravity_total), actual_(spec.actual), multiplier_(spec.multiplier),
        sim_(spec.sim) {
    build_model(spec);
    const int n = static_cast<int>(arms_.size());
    if (actual_ < 0 || actual_ >= n) throw std::invalid_argument("actual arm out of range");
    for (const PointSpec &arm : arms_) {
      if (arm.carrier < 1 || arm.carrier >= model_.njoints) throw std::invalid_argument("carrier joint out of range");
      for (const int a : arm.axes)
        if (a < 0 || a > 2) throw std::invalid_argument("axis out of range");
    }
    data_ = Data(model_);
    outputs_ = Outputs(record_kind_fields(), n);
    terms_ = make_terms(spec, n, model_.nv, outputs_);
    for (const auto &term : terms_) {
      term->check(model_, n);
      if (Task *task = term->task()) tasks_.push_back(task);
    }
    clamp_ = std::make_unique<Clamp>(spec.clamp, model_.nv);
    forces_.wrench.resize(model_.njoints, 6);
    forces_.joint.resize(model_.nv);
    forces_.arm_energy.resize(n);
    positions_.resize(n, 3);
    velocity_limit_ = spec.velocity_limit;
    if (velocity_limit_.size() != model_.nv) throw std::invalid_argument("velocity_limit does not match the chain");
    brake_ = VelocityBrake(model_, velocity_limit_, spec.brake);
    build_damping(spec);
    mass_data_ = Data(model_);
    moved_ = VectorXd::Zero(model_.nv);
    dynamics_ = Dynamics(model_);
    s_ = multiplier_.s0();
    alive_.assign(n, 1);
  }

  int arms() const { return static_cast<int>(arms_.size()); }
  int nq() const { return model_.nq; }
  int nv() const { return model_.nv; }
  long samples() const { return samples_; }
  // Over every step of the last run, recorded or not: H(0), its largest single-step rise and
  // the sum of its rises [J], the step that rose most (0: none) and the configuration at its end.
  std::tuple<double, double, double, long, VectorXd> rises() const {
    return {H_start_, H_max_rise_, H_cumulative_rise_, worst_step_, worst_q_};
  }
  // The last run's energy tank at its lowest: (level [J], step); (NaN, 0) where none ran.
  std::pair<double, long> tank_low() const {
    return tank_.on() ? std::make_pair(tank_.lowest(), tank_.lowest_step()) : std::make_pair(double(NAN), 0L);
  }
  // H (11) of the step API's last step at (q, v) [J].
  double step_energy(const VectorXd &q, const VectorXd &v) {
    check_state(q, v);
    return energy(last_, pinocchio::computeKineticEnergy(model_, data_, q, v), step_lam_);
  }
  // Per joint, on how many steps the effort clamp and the rate limit acted (the last run or the
  // step API since its reset).
  std::pair<std::vector<long>, std::vector<long>> clamp_counts() const { return clamp_->counts(); }
  // The energy the rate clamp has fed into the loop [J] (the last run, or the step API's).
  double clamp_work() const { return clamp_->rate_work(); }
  void reset_clamp() { clamp_->reset(); }

  // Forward dynamics alone (the self-check against pin.aba).
  VectorXd aba(const VectorXd &q, const VectorXd &v, const VectorXd &tau) {
    check_state(q, v);
    return pinocchio::aba(model_, data_, q, v, tau);
  }

  // The controller at (q, v) for multiplier lam, as SubsystemSum.evaluate (the arrays of its
  // ControlOutput, by the same names in the bindings).
  Evaluation evaluate(const VectorXd &q, const VectorXd &v, double lam, double gravity_total, double t) {
    check_state(q, v);
    time_ = t;
    Eval out;
    control(q, v, lam, gravity_total, out, true);
    return {out.tau, out.delta, positions_, forces_.arm_energy, out.E, out.Q, out.U, out.manipulability, outputs_};
  }

  // A node's answer: (tau, delta) at (q, v) for multiplier lam, its spread guards times `scale`.
  std::pair<VectorXd, VectorXd> answer(const VectorXd &q, const VectorXd &v, double lam, double gravity_total,
                                       double scale = 1) {
    check_state(q, v);
    Eval out;
    for (const auto &term : terms_)
      if (term->spread()) term->set_scale(scale);
    control(q, v, lam, gravity_total, out, false);
    for (const auto &term : terms_)
      if (term->spread()) term->set_scale(1);
    return {out.tau, out.delta};
  }

  // The step API (controller.Controller): tau at (q, v, lambda(s)), then s advanced by dt with the
  // rate of the same state (eq. (19), explicit Euler). The evaluation is kept for X and record().
  VectorXd step(const VectorXd &q, const VectorXd &v, double dt) {
    check_state(q, v);
    step_lam_ = multiplier_.value(s_);
    time_ = step_at_ = step_time_;
    control(q, v, step_lam_, gravity_total_, last_, true);
    if (clamp_->on()) clamp_->apply(last_.tau, dt, true, &v, motor());
    if (brake_.on()) {  // the plant's step, foreseen: ABA's acceleration under the motors' torque
      VectorXd accel = brake_.free_accel(model_, q, v, plant_torque(last_.tau)), force;
      if (brake_.apply(model_, q, v, dt, accel, force)) last_.tau -= force;
    }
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
    if (clamp_->on()) clamp_->apply(out.tau, step_dt_, false, nullptr, motor());
    return out.tau;
  }
  // The record (io/record.py's arrays) that record() writes into (the bindings keep it alive).
  void bind(const Record &rec) { bound_ = rec; }
  // Write the last step's sample into row ``row`` of the bound record, at state (q, v), time t.
  void record(long row, double t, const VectorXd &q, const VectorXd &v) {
    check_state(q, v);
    if (bound_.t == nullptr) throw std::invalid_argument("no record is bound");
    write_sample(bound_, row, t, q, v, step_lam_, last_, pinocchio::computeKineticEnergy(model_, data_, q, v));
  }
  // A new fixed position target [m] of arm ``arm`` from the next step on.
  void set_target(int arm, const Vector3d &target) {
    if (arm < 0 || arm >= static_cast<int>(arms_.size())) throw std::out_of_range("arm out of range");
    for (Task *task : tasks_)
      if (task->arm() == arm) task->set_target(target);
    release(arm);
  }
  // New position-task weights [N/m] of arm ``arm`` from the next step on (what it holds goes).
  void set_weight(int arm, const VectorXd &weight) {
    if (arm < 0 || arm >= static_cast<int>(arms_.size())) throw std::out_of_range("arm out of range");
    for (Task *task : tasks_)
      if (task->arm() == arm) task->set_weight(weight);
    release(arm);
  }
  // A new fixed target rotation (world) of arm ``arm`` from the next step on.
  void set_rotation_target(int arm, const Matrix3d &target) {
    if (arm < 0 || arm >= static_cast<int>(arms_.size())) throw std::out_of_range("arm out of range");
    for (Task *task : tasks_)
      if (task->arm() == arm) task->set_rotation(target);
    release(arm);
  }
  // Obstacle ``index`` at (rotation, position) [m] in the world from the next step on.
  void set_obstacle(int index, const Matrix3d &rotation, const Vector3d &position) {
    for (auto &term : terms_) term->move_obstacle(index, rotation, position);
  }
  // The spec's targets and paths again (the step API's reset).
  void reset_targets() {
    for (auto &term : terms_) term->reset();
    release();
  }
  // Drop what the arms hold (law/hold.py; -1: every arm), as a new target does.
  void release(int arm = -1) {
    for (ArmDamping &work : arm_damping_)
      if (arm < 0 || work.arm() == arm) work.release();
  }
  double s() const { return s_; }
  void set_s(double s) { s_ = s; }
  double time() const { return step_time_; }
  void set_time(double t) { step_time_ = t; }
  // The moving targets' pace (the energy tank's sigma) of the step API's next steps.
  double pace() const { return pace_; }
  void set_pace(double pace) { pace_ = pace; }
  double lam() const { return multiplier_.value(s_); }
  RowsX3 X() const { return step_X_; }

  // Whole simulation from (q0, v = 0, s0), as simulation._python_loop, into rec (record.py's
  // arrays). With ``hooks.torques`` (the subsystem nodes), tau and delta of each step come from
  // there instead, and alive is recorded. Returns (samples written, step at which the state
  // became non-finite or -1); if a hook throws, the exception passes through and ``samples``
  // tells how many rows are written.
  std::pair<long, long> run(const VectorXd &q0, const Record &columns, const RunHooks &hooks) {
    const int n = static_cast<int>(arms_.size()), m = model_.nv, nq = model_.nq;
    check_state(q0, VectorXd::Zero(m));
    if (columns.n != n || columns.m != m || columns.nq != nq)
      throw std::invalid_argument("the record's shapes do not match the loop");
    samples_ = 0;
    hooks_ = &hooks;
    step_ = 0;
    alive_.assign(n, 1);
    clamp_->reset();
    release();
    const double dt = sim_.dt;

    VectorXd q = q0, v = VectorXd::Zero(m), q_next(nq);
    double s = multiplier_.s0();
    Eval out;
    tank_ = Tank({sim_.tank_initial, sim_.tank_cap});
    time_ = 0, pace_ = tank_.pace();  // the moving targets' clock and its pace (tank.hpp)
    double lam = dynamics(q, v, s, out, true);
    long k = 0;
    // H (11) at every step, recorded or not: its largest single-step rise and the sum of its rises
    // (12); ABA in dynamics(q, v) left the bodies' velocities at (q, v) in data_, as the
    // forward kinematics of computeKineticEnergy(model, data, q, v) would
    double kinetic = pinocchio::computeKineticEnergy(model_, data_);
    double H = energy(out, kinetic, lam);  // (11) + U
    H_start_ = H, H_max_rise_ = 0, H_cumulative_rise_ = 0, worst_step_ = 0, worst_q_ = q;
    if (tank_.on()) tank_.account(H);
    auto record = [&](long row, double time) { write_sample(columns, row, time, q, v, lam, out, kinetic); };
    record(0, 0.0);
    for (long step = 1; step <= sim_.steps; ++step) {
      step_ = step;  // what the nodes are asked (the stages of RK4 are not run with nodes)
      const double clock = time_;
      advance(q, v, s, out, q_next);
      if (!std::isfinite(v.squaredNorm() + q.squaredNorm() + s)) return {k + 1, step};
      tick_clock(clock, step);
      const bool keep = step % sim_.record_every == 0 || step == sim_.steps;
      lam = dynamics(q, v, s, out, keep);
      kinetic = pinocchio::computeKineticEnergy(model_, data_);  // at (q, v), as above
      H = watch(H, energy(out, kinetic, lam), step, q);
      if (keep) record(++k, step * dt);
      if (clamp_->rate_work() > std::abs(H_start_)) {  // the clamp fed the loop more than H(0)
        if (!keep) record(++k, step * dt);
        return {k + 1, step};
      }
      if (step % hooks.report_every == 0) {
        if (hooks.interrupted) hooks.interrupted();
        if (hooks.progress) hooks.progress(step * dt, sim_.duration);
      }
    }
    hooks_ = nullptr;
    return {k + 1, -1};
  }

 private:
  // The moving targets' clock after step ``step`` from ``clock``: t, or at the pace of the step
  // where a tank runs; the next step's pace is then what the tank holds (tank.hpp).
  void tick_clock(double clock, long step) {
    if (!tank_.on()) {
      time_ = step * sim_.dt;
      return;
    }
    time_ = clock + pace_ * sim_.dt;
    pace_ = tank_.pace();
  }
  // H of step ``step`` at configuration q after H_last [J]: its largest single-step rise, the sum
  // of its rises and the tank's account of it; returns H.
  double watch(double H_last, double H, long step, const VectorXd &q) {
    if (H - H_last > H_max_rise_) {
      H_max_rise_ = H - H_last;
      worst_step_ = step;
      worst_q_ = q;
    }
    H_cumulative_rise_ += std::max(H - H_last, 0.0);
    if (tank_.on()) tank_.account(H);  // its rise paid from the tank
    return H;
  }

  // The chain from its joints, in Pinocchio's order (every parent before its children).
  void build_model(const LoopSpec &spec) {
    int previous = 0;
    for (const JointSpec &joint : spec.joints) {
      const int parent = joint.parent >= 0 ? joint.parent : previous;
      if (parent > previous) throw std::invalid_argument("a joint's parent must come before it");
      const pinocchio::SE3 M(Matrix3d(joint.placement.topLeftCorner<3, 3>()),
                             Vector3d(joint.placement.topRightCorner<3, 1>()));
      const auto id = model_.addJoint(parent, make_joint(joint), M, "joint" + std::to_string(previous + 1));
      model_.inertias[id] = pinocchio::Inertia(joint.mass, joint.com, pinocchio::Symmetric3(joint.inertia));
      previous = static_cast<int>(id);
    }
    if (spec.armature.size() != model_.nv) throw std::invalid_argument("armature does not match the chain");
    model_.armature = spec.armature;
    model_.gravity.linear(spec.gravity);
  }

  // Each arm's damping: a constant diagonal summed once into damping_, the others kept to work
  // at each evaluation (damping.hpp's ArmDamping).
  void build_damping(const LoopSpec &spec) {
    const int n = static_cast<int>(arms_.size());
    if (static_cast<int>(spec.damping.size()) != n) throw std::invalid_argument("damping needs one entry per arm");
    damping_ = VectorXd::Zero(model_.nv);
    for (int a = 0; a < n; ++a) {
      std::vector<const Task *> mine;
      for (const Task *task : tasks_)
        if (task->arm() == a && task->size() > 0) mine.push_back(task);
      ArmDamping arm(a, make_damping(spec.damping[a], model_.nv), mine, spec.damping[a].feedforward);
      if (const VectorXd *diagonal = arm.constant()) {
        damping_ += *diagonal;
      } else {
        arm_damping_.push_back(std::move(arm));
      }
    }
  }

  struct Eval {
    VectorXd tau, delta, accel;
    double E = 0, Q = 0, U = 0, manipulability = 0, s_rate = 0;
  };

  // What the clamps add the law's torque to: the gravity a plant compensating it adds, else none.
  const VectorXd *motor() const { return sim_.plant_gravity ? &dynamics_.last_gravity() : nullptr; }
  // What the motors give for the law's tau: tau, plus g(theta) where the plant adds it.
  VectorXd plant_torque(const VectorXd &tau) const {
    return sim_.plant_gravity ? VectorXd(tau + dynamics_.last_gravity()) : tau;
  }

  // H of eq. (11) plus the guards' U [J], V = kinetic (12).
  double energy(const Eval &out, double kinetic, double lam) const {
    return kinetic + out.E + static_cast<double>(arms_.size()) * lam * out.Q + out.U;
  }

  // Sample ``row`` of the record: the state, what the law gave there (out, with the arms'
  // positions and energies of the same evaluation), V = ``kinetic`` (12) and H, eq. (11).
  void write_sample(const Record &c, long row, double time, const VectorXd &q, const VectorXd &v, double lam,
                    const Eval &out, double kinetic) {
    const int n = static_cast<int>(arms_.size()), m = model_.nv, nq = model_.nq;
    if (row < 0 || row >= c.capacity) throw std::out_of_range("record arrays are too short");
    c.t[row] = time;
    Eigen::Map<VectorXd>(c.q + row * nq, nq) = q;
    Eigen::Map<VectorXd>(c.v + row * m, m) = v;
    Eigen::Map<VectorXd>(c.tau + row * m, m) = out.tau;
    Eigen::Map<VectorXd>(c.E_arms + row * n, n) = forces_.arm_energy;
    Eigen::Map<RowsX3>(c.X + row * 3 * n, n, 3) = positions_;
    for (size_t k = 0; k < c.kinds.size(); ++k) {  // the kinds' fields, by the same names
      const VectorXd &values = outputs_.values(static_cast<int>(k));
      Eigen::Map<VectorXd>(c.kinds[k] + row * values.size(), values.size()) = values;
    }
    c.V[row] = kinetic;
    c.E[row] = out.E;
    c.lam[row] = lam;
    c.Q[row] = out.Q;
    c.U[row] = out.U;
    c.w[row] = out.manipulability;
    c.H[row] = energy(out, kinetic, lam);  // (11) + U
    c.tank[row] = tank_.on() ? tank_.level() : NAN;
    c.clock[row] = time_;
    for (int i = 0; i < n; ++i) c.alive[row * n + i] = alive_[i] != 0;
    samples_ = row + 1;
  }

  void check_state(const VectorXd &q, const VectorXd &v) const {
    if (q.size() != model_.nq || v.size() != model_.nv) throw std::invalid_argument("q or v has the wrong size");
  }

  // Eqs. (8)-(10) and (13) for all arms at once: every term in order (the tasks' world wrenches,
  // summed from the leaves toward the base and dotted with the world joint Jacobian's columns, make
  // delta; the others add joint-space forces), then the damping, the gravity shares and the
  // feedforward of moving targets.
  void control(const VectorXd &q, const VectorXd &v, double lam, double gravity_total, Eval &out,
               bool manipulability_too) {
    const int n = static_cast<int>(arms_.size()), m = model_.nv;
    pinocchio::computeJointJacobians(model_, data_, q);
    for (int i = 0; i < n; ++i) positions_.row(i) = world_point(data_, arms_[i]).transpose();
    forces_.wrench.setZero();
    forces_.joint.setZero();
    forces_.arm_energy.setZero();
    forces_.Q = forces_.U = 0;
    outputs_.start();
    const State state{model_, data_, q, v, positions_, time_, lam, pace_};
    for (const auto &term : terms_) term->apply(state, forces_, outputs_);
    out.E = forces_.arm_energy.sum();  // (13)
    Wrenches &wrench = forces_.wrench;
    for (int j = model_.njoints - 1; j >= 2; --j)  // from the leaves toward the base
      if (model_.parents[j] > 0) wrench.row(model_.parents[j]) += wrench.row(j);
    out.delta.resize(m);
    for (int j = 1; j < model_.njoints; ++j) {
      const int iv = model_.idx_vs[j];
      out.delta[iv] = data_.J.col(iv).dot(wrench.row(j).transpose());  // (10), summed
    }
    out.Q = forces_.Q;
    out.U = forces_.U;
    if (manipulability_too) {  // of the actual arm, recorded
      const PointSpec &tip = arms_[actual_];
      const Vector3d p = positions_.row(actual_).transpose();
      out.manipulability = manipulability(rows(point_jacobian(model_, data_, tip.carrier, p), tip.axes));
    }
    const VectorXd &g = dynamics_.gravity(model_, data_);
    out.tau = out.delta + forces_.joint - damping_.cwiseProduct(v) + gravity_total * g;  // (8), (9)
    if (!arm_damping_.empty()) damp_arms(state, v, out.tau);
  }

  // The arms whose damping does work at each evaluation (a posture-dependent B^i, a moving
  // target's feedforward): each computes anew what it holds where the posture has moved (M(theta)
  // computed once for all of them), then adds its torque.
  void damp_arms(const State &state, const VectorXd &v, VectorXd &tau) {
    std::unique_ptr<Eigen::LLT<MatrixXd>> mass;
    for (ArmDamping &arm : arm_damping_) {
      if (arm.stale(model_, state.q, moved_)) {
        if (!mass) {
          pinocchio::crba(model_, mass_data_, state.q);
          MatrixXd &M = mass_data_.M;
          M.triangularView<Eigen::StrictlyLower>() = M.transpose().triangularView<Eigen::StrictlyLower>();
          mass = std::make_unique<Eigen::LLT<MatrixXd>>(M);
        }
        MatrixXd point;  // its own point's Jacobian (a relation's floor damps that branch's self-motion)
        if (arm.needs_point())
          point = point_jacobian(model_, data_, arms_[arm.arm()].carrier, positions_.row(arm.arm()).transpose()).topRows(3);
        arm.hold(state, mass_data_.M, *mass, point);
      }
      arm.apply(state, v, tau, dynamics_, velocity_limit_);
    }
  }

  // Control law, ABA and the lambda dynamics at (q, v, s); returns lambda. The manipulability
  // is only recorded, so only computed where the sample is kept.
  // ``new_step``: the evaluation at a step's start (not an RK4 stage) moves the torque clamp on.
  double dynamics(const VectorXd &q, const VectorXd &v, double s, Eval &out, bool recorded = false,
                  bool new_step = true) {
    const double lam = multiplier_.value(s);
    control(q, v, lam, gravity_total_, out, recorded);
    if (hooks_ != nullptr && hooks_->torques) {  // the nodes' sum replaces the in-process law
      hooks_->torques(step_, time_, q, v, lam, out.tau, out.delta, alive_);
      if (out.tau.size() != model_.nv || out.delta.size() != model_.nv)
        throw std::invalid_argument("torques returned arrays of the wrong size");
    }
    if (clamp_->on()) clamp_->apply(out.tau, sim_.dt, new_step, &v, motor());
    out.accel = pinocchio::aba(model_, data_, q, v, plant_torque(out.tau));
    if (brake_.on() && new_step) {  // a semi-implicit Euler step (RK4 is refused with it)
      VectorXd force;
      if (brake_.apply(model_, q, v, sim_.dt, out.accel, force)) out.tau -= force;
    }
    out.s_rate = multiplier_.rate(s, out.delta.norm(), out.Q);
    return lam;
  }

  // The state (q, v, s) one step on by the run's integrator (sim/integrators.py's INTEGRATORS);
  // `out` holds the derivatives at the step's start. `q_next`: scratch (nq).
  void advance(VectorXd &q, VectorXd &v, double &s, Eval &out, VectorXd &q_next) {
    const double dt = sim_.dt;
    switch (sim_.integrator) {
      case Integrator::semi_implicit_euler:  // integrators.semi_implicit_euler
        v += out.accel * dt;
        pinocchio::integrate(model_, q, v * dt, q_next);
        q = q_next;
        s += out.s_rate * dt;
        break;
      case Integrator::rk4:
        rk4_step(q, v, s, out, time_, dt);
        break;
    }
  }

  // One classical RK4 step on (q, v, s), q moved on the joint manifold (integrators.rk4); `t`:
  // the moving targets' clock at its start, which runs at pace_.
  void rk4_step(VectorXd &q, VectorXd &v, double &s, Eval &out, double t, double dt) {
    const VectorXd a1 = out.accel, v1 = v;
    const double r1 = out.s_rate;
    VectorXd q2(model_.nq), q3(model_.nq), q4(model_.nq), q_next(model_.nq);
    pinocchio::integrate(model_, q, v1 * dt / 2, q2);
    const VectorXd v2 = v + a1 * dt / 2;
    time_ = t + pace_ * dt / 2;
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
    time_ = t + pace_ * dt;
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
  std::vector<ArmDamping> arm_damping_;  // the arms whose damping works at each evaluation
  VectorXd velocity_limit_;
  Data mass_data_;   // M(theta) (crba)
  VectorXd moved_;   // how far the posture is from where an arm's matrices are held
  Dynamics dynamics_;  // g(theta) and the reference motion's passes
  double time_ = 0;       // the moving targets' clock at the state being evaluated [s]
  double pace_ = 1;       // its rate (the energy tank's sigma, tank.hpp)
  Tank tank_;             // the last run's
  double step_time_ = 0;  // the step API's clock [s]
  std::vector<std::unique_ptr<Term>> terms_;  // the tasks first, then the others (kinds.hpp)
  std::vector<Task *> tasks_;                 // the tasks among them
  Outputs outputs_;                           // the kinds' recorded fields of the last evaluation
  Forces forces_;                             // what the terms add to
  VectorXd damping_;  // the sum of the arms' constant diagonal B^i [N m s/rad]
  double gravity_total_;
  int actual_;
  std::unique_ptr<Clamp> clamp_;
  VelocityBrake brake_;
  Multiplier multiplier_;
  SimSpec sim_;
  RowsX3 positions_;
  const RunHooks *hooks_ = nullptr;  // of the run going on
  long step_ = 0, samples_ = 0;
  double H_start_ = 0, H_max_rise_ = 0, H_cumulative_rise_ = 0;  // of the last run [J]
  long worst_step_ = 0;  // the step of the last run whose H rose most (0: none rose)
  VectorXd worst_q_;     // the configuration at its end
  double s_ = 0, step_lam_ = 0;      // the step API's multiplier state
  double step_at_ = 0;               // the time of its last step [s]
  double step_dt_ = 0;               // and its dt [s] (the clamp's rate band of its stages)
  Eval last_;                        // and its last evaluation
  RowsX3 step_X_;                    // the arms' positions at the last step
  Record bound_;                     // the record the step API writes
  std::vector<char> alive_;
};

}  // namespace virtualarm
