// The kinds of term the compiled loop knows (law/subsystem.py's TERM_KINDS), in one place: their
// specs, the arrays they record (in the record's order) and the terms a spec makes. Each module's
// header brings its part (limits.hpp: LimitSpecs, LIMIT_FIELDS, make_limit_terms; ...); a task kind
// is one line of TASKS.
#pragma once

#include <memory>
#include <vector>

#include "flats.hpp"
#include "limits.hpp"
#include "obstacles.hpp"
#include "potentials.hpp"
#include "self_collision.hpp"
#include "tasks.hpp"

namespace virtualarm {

// A compiled task kind: its name (law/tasks.py's Task.kind), the fields it records, its maker.
struct TaskKind {
  const char *name;
  const std::vector<FieldSpec> *fields;
  std::unique_ptr<Task> (*make)(const TaskSpec &, Outputs &);
};
template <typename Kind>
std::unique_ptr<Task> make_kind(const TaskSpec &spec, Outputs &outputs) {
  return std::make_unique<Kind>(spec, outputs);
}
// Every compiled task kind, in law/tasks.py's TASKS order (their fields stand so in the record).
inline const std::vector<TaskKind> TASKS = {
    {"point", &PointTask::FIELDS, make_kind<PointTask>},
    {"orientation", &OrientationTask::FIELDS, make_kind<OrientationTask>},
    {"relative", &PointTask::FIELDS, make_kind<RelativeTask>},
    {"plane", &PointTask::FIELDS, make_kind<FlatTask>},
    {"line", &PointTask::FIELDS, make_kind<FlatTask>},
};

inline std::unique_ptr<Task> make_task(const TaskSpec &spec, Outputs &outputs) {
  for (const TaskKind &kind : TASKS)
    if (spec.kind == kind.name) return kind.make(spec, outputs);
  throw std::invalid_argument("task kind " + spec.kind + " is not compiled");
}

// What virtualarm_pin.native fills in for the terms, kind by kind (each module's own part).
struct TermSpecs : LimitSpecs, ObstacleSpecs, SelfCollisionSpecs {
  std::vector<TaskSpec> tasks;  // every arm's tasks
  PotentialSpec potential;      // the common Q (every arm uses it)
};

// The kinds' fields: those of the task kinds (`tasks`) or of the others, in TERM_KINDS order, each
// once (kinds may share a field: the relative task writes the point task's X_target).
inline std::vector<FieldSpec> kind_fields(bool tasks) {
  std::vector<FieldSpec> out;
  const auto add = [&](const std::vector<const std::vector<FieldSpec> *> &kinds) {
    for (const auto *fields : kinds)
      for (const FieldSpec &f : *fields)
        if (std::none_of(out.begin(), out.end(), [&](const FieldSpec &g) { return g.name == f.name; }))
          out.push_back(f);
  };
  if (tasks) {
    for (const TaskKind &kind : TASKS) add({kind.fields});
  } else {
    add(LIMIT_FIELDS), add(OBSTACLE_FIELDS), add(SELF_COLLISION_FIELDS);
  }
  return out;
}

// The terms of `arms` arms on a chain of `nv` velocities, each bound to its fields in `outputs`:
// the tasks first, then the potential, the joint limits, the avoidance and the self pairs where they are on.
inline std::vector<std::unique_ptr<Term>> make_terms(const TermSpecs &spec, int arms, int nv, Outputs &outputs) {
  std::vector<std::unique_ptr<Term>> terms;
  for (const TaskSpec &task : spec.tasks) terms.push_back(make_task(task, outputs));
  terms.push_back(std::make_unique<PotentialTerm>(spec.potential, arms, nv));
  make_limit_terms(spec, nv, outputs, terms);
  make_obstacle_terms(spec, outputs, terms);
  make_self_collision_terms(spec, outputs, terms);
  return terms;
}

}  // namespace virtualarm
