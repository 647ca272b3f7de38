// The kinds of term the compiled loop knows (law/subsystem.py's TERM_KINDS), in one place: their
// specs, the arrays they record (in the record's order) and the terms a spec makes. A new kind is
// its header, its spec here, its fields in KINDS and its case in make_terms.
#pragma once

#include <memory>
#include <vector>

#include "limits.hpp"
#include "obstacles.hpp"
#include "potentials.hpp"
#include "tasks.hpp"

namespace virtualarm {

// What virtualarm_pin.native fills in for the terms, kind by kind.
struct TermSpecs {
  std::vector<TaskSpec> tasks;  // every arm's tasks
  PotentialSpec potential;      // the common Q (every arm uses it)
  JointLimitsSpec joint_limits;          // the arms' share of the joint limits' U (no joints: off)
  AvoidanceSpec avoidance;      // the bodies the arms watch (nothing to avoid: off)
};

// Each kind's channel and recorded fields, in the order of TERM_KINDS.
struct Kind {
  Channel channel;
  const std::vector<FieldSpec> &fields;
};
inline const std::vector<FieldSpec> NO_FIELDS = {};
inline const std::vector<Kind> KINDS = {
    {Channel::task, PointTask::FIELDS},    {Channel::task, OrientationTask::FIELDS},
    {Channel::potential, NO_FIELDS},       {Channel::guard, NO_FIELDS},
    {Channel::guard, Avoidance::FIELDS},
};

// The kinds' fields: those of the task kinds (`tasks`) or of the others, in KINDS order.
inline std::vector<FieldSpec> kind_fields(bool tasks) {
  std::vector<FieldSpec> out;
  for (const Kind &kind : KINDS)
    if ((kind.channel == Channel::task) == tasks) out.insert(out.end(), kind.fields.begin(), kind.fields.end());
  return out;
}

// The terms of `arms` arms on a chain of `nv` velocities, each bound to its fields in `outputs`:
// the tasks first, then the potential, the joint limits and the avoidance where they are on.
inline std::vector<std::unique_ptr<Term>> make_terms(const TermSpecs &spec, int arms, int nv, Outputs &outputs) {
  std::vector<std::unique_ptr<Term>> terms;
  for (const TaskSpec &task : spec.tasks) terms.push_back(make_task(task, outputs));
  terms.push_back(std::make_unique<PotentialTerm>(spec.potential, arms, nv));
  auto limits = std::make_unique<JointLimits>(spec.joint_limits, nv);
  if (limits->on()) terms.push_back(std::move(limits));
  auto avoidance = std::make_unique<Avoidance>(spec.avoidance, outputs);
  if (avoidance->on()) terms.push_back(std::move(avoidance));
  return terms;
}

}  // namespace virtualarm
