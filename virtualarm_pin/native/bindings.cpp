// The Python side of the compiled loop: every conversion between Python and the C++ core
// (spec fields, the record's arrays, dicts, bytes, callbacks) is here, and nowhere else.
//
// The core (the headers beside this file, one per kind) is the law's second implementation, on
// Pinocchio's header-only algorithms; the Python one (law/subsystem.py) is the reference, and the
// parity tests compare the two over every registered kind. virtualarm_pin.native fills one
// LoopSpec (named fields) from a system; the loop rebuilds the Pinocchio model from its joints
// (no shared library of Pinocchio is linked, so no ABI has to match) and runs whole simulations,
// writing every recorded sample straight into the arrays of io/record.py's FIELDS. A new kind is
// one class in its header, with its name in the enum that virtualarm_pin.native maps the Python
// registries onto: a name missing here is refused there by name, and the Python loop runs.
// Still one translation unit (this file includes the rest), so the build time stays.
//
// Units: SI throughout (m, rad, kg, N, N m, s).

#include <pybind11/eigen.h>
#include <pybind11/functional.h>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <cstring>
#include <string>
#include <string_view>

#include "loop.hpp"

namespace py = pybind11;
using namespace virtualarm;

namespace {

// The writable float64 C-contiguous buffer rec[key] of shape (T, cols...), checked.
double *column(py::dict rec, const char *key, long cols) {
  py::object value = rec[key];
  if (!py::isinstance<py::array_t<double, py::array::c_style>>(value))
    throw std::invalid_argument(std::string(key) + " must be a C-contiguous float64 array");
  auto a = value.cast<py::array_t<double, py::array::c_style>>();
  if (a.ndim() < 1 || a.size() != a.shape(0) * cols || a.shape(0) != py::array(rec["t"]).shape(0))
    throw std::invalid_argument(std::string(key) + " has the wrong shape");
  return a.mutable_data();
}

// The record's arrays (a dict of record.py's FIELDS), checked: exactly those the loop writes.
Record record_of(py::dict rec, const Loop &loop) {
  Record c;
  c.n = loop.arms(), c.m = loop.nv(), c.nq = loop.nq();
  for (const std::string &key : RECORDED)
    if (!rec.contains(key)) throw std::invalid_argument("the record has no " + key);
  if (rec.size() != RECORDED.size()) throw std::invalid_argument("the record has arrays this loop does not write");
  c.capacity = py::array(rec["t"]).shape(0);
  py::object alive = rec["alive"];
  if (!py::isinstance<py::array_t<bool, py::array::c_style>>(alive) || py::array(alive).size() != c.capacity * c.n)
    throw std::invalid_argument("alive must be a C-contiguous bool array (T, n)");
  c.alive = alive.cast<py::array_t<bool, py::array::c_style>>().mutable_data();
  c.t = column(rec, "t", 1), c.H = column(rec, "H", 1), c.V = column(rec, "V", 1), c.E = column(rec, "E", 1);
  c.lam = column(rec, "lam", 1), c.Q = column(rec, "Q", 1), c.U = column(rec, "U", 1);
  c.w = column(rec, "manipulability", 1), c.tank = column(rec, "tank", 1);
  c.clock = column(rec, "clock", 1);
  c.q = column(rec, "q", c.nq), c.v = column(rec, "v", c.m), c.tau = column(rec, "tau", c.m);
  c.E_arms = column(rec, "E_arms", c.n), c.X = column(rec, "X", 3 * c.n);
  for (const FieldSpec &f : record_kind_fields())  // the kinds' fields, by name
    c.kinds.push_back(column(rec, f.name.c_str(), (f.per_arm ? c.n : 1) * f.width));
  return c;
}

// The law at one state as a dict: the sum's arrays and every kind's fields (per arm: one row each).
py::dict evaluate(Loop &loop, const VectorXd &q, const VectorXd &v, double lam, double gravity_total, double t) {
  const Evaluation out = loop.evaluate(q, v, lam, gravity_total, t);
  py::dict d;
  d["tau"] = out.tau, d["delta"] = out.delta, d["X"] = out.X, d["E"] = out.E, d["E_arms"] = out.E_arms;
  d["Q"] = out.Q, d["U"] = out.U, d["manipulability"] = out.manipulability;
  const auto &fields = out.outputs.fields();
  for (size_t k = 0; k < fields.size(); ++k) {
    const FieldSpec &f = fields[k];
    const VectorXd &values = out.outputs.values(static_cast<int>(k));
    if (!f.per_arm && f.width == 1)
      d[f.name.c_str()] = values[0];
    else if (f.per_arm && f.width > 1)
      d[f.name.c_str()] = py::array_t<double>(std::vector<py::ssize_t>{values.size() / f.width, f.width}, values.data());
    else
      d[f.name.c_str()] = values;
  }
  return d;
}

// A node's answer: tau|delta as raw float64 bytes for state = q|v as raw float64 bytes.
py::bytes answer(Loop &loop, py::bytes state, double lam, double gravity_total, double scale) {
  const std::string_view raw(state);
  const int nq = loop.nq(), nv = loop.nv();
  if (raw.size() != sizeof(double) * (nq + nv)) throw std::invalid_argument("state has the wrong size");
  std::vector<double> buffer(nq + nv);
  std::memcpy(buffer.data(), raw.data(), raw.size());
  const auto [tau, delta] = loop.answer(Eigen::Map<const VectorXd>(buffer.data(), nq),
                                        Eigen::Map<const VectorXd>(buffer.data() + nq, nv), lam, gravity_total,
                                        scale);
  std::string reply(2 * nv * sizeof(double), '\0');
  std::memcpy(reply.data(), tau.data(), nv * sizeof(double));
  std::memcpy(reply.data() + nv * sizeof(double), delta.data(), nv * sizeof(double));
  return py::bytes(reply);
}

// A whole run into rec; progress(t, duration) and torques(step, t, q, v, lam, law) -> (tau, delta,
// alive) are Python callables or None (law: the in-process law's (tau, delta) at that state);
// Ctrl-C stops it (checked with the progress).
std::pair<long, long> run(Loop &loop, const VectorXd &q0, py::dict rec, py::object progress, long report_every,
                          py::object torques) {
  const Record columns = record_of(rec, loop);
  RunHooks hooks;
  hooks.report_every = report_every;
  hooks.interrupted = [] {
    if (PyErr_CheckSignals() != 0) throw py::error_already_set();
  };
  if (!progress.is_none()) hooks.progress = [&](double t, double duration) { progress(t, duration); };
  if (!torques.is_none())
    hooks.torques = [&](long step, double t, const VectorXd &q, const VectorXd &v, double lam, VectorXd &tau,
                        VectorXd &delta, std::vector<char> &alive) {
      // tau and delta hold the in-process law's on entry: the plant holds the nodes' sums to them
      const py::tuple out = torques(step, t, q, v, lam, py::make_tuple(tau, delta));
      tau = out[0].cast<VectorXd>();
      delta = out[1].cast<VectorXd>();
      const auto flags = out[2].cast<py::array_t<bool, py::array::c_style | py::array::forcecast>>();
      if (flags.size() != static_cast<long>(alive.size()))
        throw std::invalid_argument("torques returned arrays of the wrong size");
      for (size_t i = 0; i < alive.size(); ++i) alive[i] = flags.data()[i];
    };
  return loop.run(q0, columns, hooks);
}

// A kind enum in Python, its values named (in order) as the Python registry names them.
template <typename Enum>
void names(py::module_ &mod, const char *name, const std::vector<const char *> &values) {
  py::enum_<Enum> kinds(mod, name);
  for (size_t i = 0; i < values.size(); ++i) kinds.value(values[i], static_cast<Enum>(i));
}

// The registries' names and the build's constants.
void bind_constants(py::module_ &mod) {
  std::vector<std::string> tasks;  // the compiled task kinds, by their names
  for (const TaskKind &kind : TASKS) tasks.push_back(kind.name);
  mod.attr("TASKS") = tasks;
  mod.attr("DAMPINGS") = DAMPING_NAMES;
  names<PotentialKind>(mod, "PotentialKind", POTENTIAL_NAMES);
  names<PathKind>(mod, "PathKind", PATH_NAMES);
  names<Integrator>(mod, "Integrator", INTEGRATOR_NAMES);
  mod.attr("JOINTS") = JOINTS;
  mod.attr("RECORDED") = RECORDED;
  mod.attr("HAS_COAL") = HAS_COAL;
  mod.attr("HOLD") = HOLD;  // law/hold.py's (tests/test_damping.py checks they agree)
#ifndef VIRTUALARM_NO_COAL
  mod.attr("COAL_VERSION") = COAL_VERSION;  // the headers it was built with (libcoal is linked: must match)
#else
  mod.attr("COAL_VERSION") = "";
#endif

}

#define FIELD(Class, name) .def_readwrite(#name, &Class::name)
// The specs of the chain, the tasks, the paths and the potential.
void bind_task_specs(py::module_ &mod) {
  py::class_<JointSpec>(mod, "JointSpec")
      .def(py::init<>()) FIELD(JointSpec, kind) FIELD(JointSpec, parent) FIELD(JointSpec, axis) FIELD(JointSpec, placement)
          FIELD(JointSpec, mass) FIELD(JointSpec, com) FIELD(JointSpec, inertia);
  py::class_<PointSpec>(mod, "PointSpec")
      .def(py::init<>()) FIELD(PointSpec, carrier) FIELD(PointSpec, local) FIELD(PointSpec, rotation)
          FIELD(PointSpec, axes);
  py::class_<TaskSpec>(mod, "TaskSpec")
      .def(py::init<>()) FIELD(TaskSpec, kind) FIELD(TaskSpec, arm) FIELD(TaskSpec, point) FIELD(TaskSpec, target)
          FIELD(TaskSpec, target_rotation) FIELD(TaskSpec, weight) FIELD(TaskSpec, path)
              FIELD(TaskSpec, other) FIELD(TaskSpec, offset) FIELD(TaskSpec, vectors);
  py::class_<PathSpec>(mod, "PathSpec")
      .def(py::init<>()) FIELD(PathSpec, kind) FIELD(PathSpec, points) FIELD(PathSpec, times)
          FIELD(PathSpec, min_jerk) FIELD(PathSpec, center) FIELD(PathSpec, u) FIELD(PathSpec, w)
              FIELD(PathSpec, radius) FIELD(PathSpec, frequency) FIELD(PathSpec, start);
  py::class_<PotentialSpec>(mod, "PotentialSpec")
      .def(py::init<>()) FIELD(PotentialSpec, kind) FIELD(PotentialSpec, epsilon) FIELD(PotentialSpec, sign)
          FIELD(PotentialSpec, q_start) FIELD(PotentialSpec, points);
}

// The specs of the guards, the damping, the clamps, the multiplier, the run and the loop.
void bind_loop_specs(py::module_ &mod) {
  py::class_<JointLimitsSpec>(mod, "JointLimitsSpec")
      .def(py::init<>()) FIELD(JointLimitsSpec, q_index) FIELD(JointLimitsSpec, v_index) FIELD(JointLimitsSpec, lower)
          FIELD(JointLimitsSpec, upper) FIELD(JointLimitsSpec, margin) FIELD(JointLimitsSpec, stiffness) FIELD(JointLimitsSpec, share)
              FIELD(JointLimitsSpec, inertia) FIELD(JointLimitsSpec, braking);
  py::class_<ShapeSpec>(mod, "ShapeSpec")
      .def(py::init<>()) FIELD(ShapeSpec, shape) FIELD(ShapeSpec, dimensions) FIELD(ShapeSpec, vertices)
          FIELD(ShapeSpec, rotation) FIELD(ShapeSpec, position) FIELD(ShapeSpec, joint) FIELD(ShapeSpec, centre)
              FIELD(ShapeSpec, bound);
  py::class_<AvoidanceSpec>(mod, "AvoidanceSpec")
      .def(py::init<>()) FIELD(AvoidanceSpec, obstacles) FIELD(AvoidanceSpec, bodies) FIELD(AvoidanceSpec, paths)
          FIELD(AvoidanceSpec, distance)
          FIELD(AvoidanceSpec, gain);
  py::class_<SelfCollisionSpec>(mod, "SelfCollisionSpec")
      .def(py::init<>()) FIELD(SelfCollisionSpec, bodies) FIELD(SelfCollisionSpec, pairs)
          FIELD(SelfCollisionSpec, distance) FIELD(SelfCollisionSpec, gain);
  py::class_<DampingSpec>(mod, "DampingSpec")
      .def(py::init<>()) FIELD(DampingSpec, kind) FIELD(DampingSpec, diagonal) FIELD(DampingSpec, ratio)
          FIELD(DampingSpec, floor) FIELD(DampingSpec, branch) FIELD(DampingSpec, own) FIELD(DampingSpec, feedforward);
  py::class_<ClampSpec>(mod, "ClampSpec").def(py::init<>()) FIELD(ClampSpec, effort) FIELD(ClampSpec, rate);
  py::class_<MultiplierSpec>(mod, "MultiplierSpec")
      .def(py::init<>()) FIELD(MultiplierSpec, gmax) FIELD(MultiplierSpec, s0) FIELD(MultiplierSpec, alpha)
          FIELD(MultiplierSpec, alpha_times_gprime);
  py::class_<SimSpec>(mod, "SimSpec")
      .def(py::init<>()) FIELD(SimSpec, integrator) FIELD(SimSpec, dt) FIELD(SimSpec, duration)
          FIELD(SimSpec, steps) FIELD(SimSpec, record_every) FIELD(SimSpec, plant_gravity)
              FIELD(SimSpec, tank_initial) FIELD(SimSpec, tank_cap);
  py::class_<LoopSpec>(mod, "LoopSpec")
      .def(py::init<>()) FIELD(LoopSpec, joints) FIELD(LoopSpec, armature) FIELD(LoopSpec, gravity)
          FIELD(LoopSpec, arms) FIELD(LoopSpec, tasks) FIELD(LoopSpec, damping) FIELD(LoopSpec, velocity_limit) FIELD(LoopSpec, brake)
              FIELD(LoopSpec, gravity_total)
              FIELD(LoopSpec, actual) FIELD(LoopSpec, potential) FIELD(LoopSpec, joint_limits)
                  FIELD(LoopSpec, avoidance) FIELD(LoopSpec, self_collision) FIELD(LoopSpec, clamp) FIELD(LoopSpec, multiplier) FIELD(LoopSpec, sim);
}
#undef FIELD

void bind_loop(py::module_ &mod) {
  py::class_<Loop>(mod, "Loop")
      .def(py::init<const LoopSpec &>(), py::arg("spec"))
      .def_property_readonly("nq", &Loop::nq)
      .def_property_readonly("nv", &Loop::nv)
      .def_property_readonly("samples", &Loop::samples)
      .def_property_readonly("rises", &Loop::rises)
      .def_property_readonly("tank_low", &Loop::tank_low)
      .def("step_energy", &Loop::step_energy)
      .def("aba", &Loop::aba)
      .def("evaluate", &evaluate, py::arg("q"), py::arg("v"), py::arg("lam"), py::arg("gravity_total"),
           py::arg("t") = 0.0)
      .def("answer", &answer, py::arg("state"), py::arg("lam"), py::arg("gravity_total"), py::arg("scale") = 1.0)
      .def("run", &run)
      .def("step", &Loop::step)
      .def(
          "bind", [](Loop &loop, py::dict rec) { loop.bind(record_of(rec, loop)); }, py::keep_alive<1, 2>())
      .def("record", &Loop::record)
      .def("torque", &Loop::torque)
      .def("set_target", &Loop::set_target)
      .def("set_rotation_target", &Loop::set_rotation_target)
      .def("set_weight", &Loop::set_weight)
      .def("reset_targets", &Loop::reset_targets)
      .def("release", &Loop::release, py::arg("arm") = -1)
      .def("set_obstacle", &Loop::set_obstacle)
      .def("clamp_counts", &Loop::clamp_counts)
      .def_property_readonly("clamp_work", &Loop::clamp_work)
      .def("reset_clamp", &Loop::reset_clamp)
      .def_property("s", &Loop::s, &Loop::set_s)
      .def_property("time", &Loop::time, &Loop::set_time)
      .def_property("pace", &Loop::pace, &Loop::set_pace)
      .def_property_readonly("lam", &Loop::lam)
      .def_property_readonly("X", &Loop::X);
}

}  // namespace

PYBIND11_MODULE(_native, mod) {
  mod.doc() = "Compiled closed loop of virtual arms (see virtualarm_pin.native).";
  bind_constants(mod);
  bind_task_specs(mod);
  bind_loop_specs(mod);
  bind_loop(mod);
}
