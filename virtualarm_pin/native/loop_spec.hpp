// What the compiled loop is built from and writes into (loop.hpp's Loop): its spec, the record's
// arrays, the hooks a run calls, an evaluation of the law. The bindings (bindings.cpp) fill these.
#pragma once

#include <functional>
#include <string>
#include <vector>

#include "damping.hpp"
#include "kinds.hpp"
#include "limits.hpp"
#include "multiplier.hpp"

namespace virtualarm {

enum class Integrator { semi_implicit_euler, rk4 };  // sim/integrators.py's INTEGRATORS:
inline const std::vector<const char *> INTEGRATOR_NAMES = {"semi_implicit_euler", "rk4"};

// The arrays of io/record.py's FIELDS that run() writes: the state, the task kinds' fields, the
// energies, the other kinds' fields (put together as record.py puts them).
inline std::vector<std::string> recorded() {
  std::vector<std::string> names = {"t", "q", "v", "tau", "X"};
  for (const FieldSpec &f : kind_fields(true)) names.push_back(f.name);
  for (const char *name : {"H", "V", "E", "lam", "Q", "U", "manipulability", "E_arms", "alive", "tank", "clock"})
    names.push_back(name);
  for (const FieldSpec &f : kind_fields(false)) names.push_back(f.name);
  return names;
}
inline const std::vector<std::string> RECORDED = recorded();
// The kinds' fields in the record's order (the Outputs of the loop hold them so).
inline std::vector<FieldSpec> record_kind_fields() {
  std::vector<FieldSpec> fields = kind_fields(true), others = kind_fields(false);
  fields.insert(fields.end(), others.begin(), others.end());
  return fields;
}

struct SimSpec {
  Integrator integrator = Integrator::semi_implicit_euler;
  double dt = 1e-3, duration = 1;
  long steps = 1, record_every = 1;
  bool plant_gravity = false;  // the plant adds g(theta) to tau ([robot] gravity_compensation = "plant")
  double tank_initial = 0, tank_cap = 0;  // the run's energy tank [J] (tank.hpp; a cap of 0: none)
};

struct LoopSpec : TermSpecs {  // the terms' specs, kind by kind (kinds.hpp), and the rest:
  std::vector<JointSpec> joints;
  VectorXd armature;
  Vector3d gravity = Vector3d(0, 0, -9.81);
  std::vector<PointSpec> arms;       // each arm's virtual end-effector (X)
  std::vector<DampingSpec> damping;  // each arm's B^i (damping.hpp)
  VectorXd velocity_limit;            // the model's joint velocity limits (inf: none) [rad/s or m/s]
  bool brake = false;                 // the velocity brake holds them ([limits] velocity, brake.hpp)
  double gravity_total = 1;      // sum of the arms' gravity shares
  int actual = 0;                // the arm whose manipulability is recorded
  ClampSpec clamp;
  MultiplierSpec multiplier;
  SimSpec sim;
};

// The arrays of a record (io/record.py's FIELDS): one writable C-contiguous buffer per name,
// one row per sample, ``capacity`` rows; the bindings fill it from the Python arrays, checked.
struct Record {
  long capacity = 0;
  int n = 0, m = 0, nq = 0;  // arms, joints, configuration size
  bool *alive = nullptr;
  double *t = nullptr, *H, *V, *E, *lam, *Q, *U, *w, *q, *v, *tau, *E_arms, *X, *tank, *clock;
  std::vector<double *> kinds;  // the kinds' fields, in the order of record_kind_fields()
};

// What a run asks of its caller: progress, interruption (throws to stop) and, for the subsystem
// nodes, the torques: (step, t, q, v, lam) -> tau, delta (the law's on entry) and which arms
// answered (alive).
struct RunHooks {
  long report_every = 1;
  std::function<void(double t, double duration)> progress;
  std::function<void()> interrupted;
  std::function<void(long, double, const VectorXd &, const VectorXd &, double, VectorXd &, VectorXd &,
                     std::vector<char> &)>
      torques;
};

// The law at one state, as law/subsystem.py's ControlOutput (the kinds' fields in `outputs`).
struct Evaluation {
  VectorXd tau, delta;
  RowsX3 X;
  VectorXd E_arms;
  double E, Q, U, manipulability;
  Outputs outputs;
};

}  // namespace virtualarm
