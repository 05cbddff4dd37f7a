"""A robot that carries a tool set (``--tool A+B+...``): the arm works with the first tool, a tool changer on
the platform holds the others, and what one tool leaves goes to the next.

The trial runs its passes (one side of the row or both) with the mounted tool. Then, for each spare tool
in order, the targets the tools so far left and another tool may make (:func:`for_another_tool`: refused
for access or force, stalled on wood beyond the tool, or closed on nothing without harm) are planned and
cut with it, on the vine as the earlier passes left it; the records of the tries become one per target
(:func:`combine`). Each change of tool, and the change back to the mounted tool at the end, takes
:data:`TOOL_CHANGE_S` of the cycle.
"""

from __future__ import annotations

import dataclasses

from control.planner import COLLISION, INSUFFICIENT_FORCE, UNREACHABLE
from vinebench.attempts import CutAttempt
from vinebench.cut_targets import merge_retry
from vinebench.sim_targets import cut_nothing_harmlessly

#: [s] one change of tool: the arm docks its tool in the platform's rack and locks on the next, as a
#: robotic tool changer does. A model choice: a changer locks in about a second, the arm's trip to the
#: rack and back takes the rest.
TOOL_CHANGE_S = 8.0
#: Refusal reasons another tool may get past: its jaw, body or force differ.
TOOL_REASONS = (COLLISION, UNREACHABLE, INSUFFICIENT_FORCE)


def for_another_tool(attempt: CutAttempt, target, force_limit_n: float) -> bool:
    """Whether another tool may make the cut ``attempt`` (at ``target``) did not: refused for a reason in
    :data:`TOOL_REASONS`, stalled on wood beyond the tool, or executed without cutting and without pressing
    kept wood or the trellis harder than ``force_limit_n`` [N]
    (:func:`vinebench.sim_targets.cut_nothing_harmlessly`)."""
    if not attempt.executed:
        return attempt.reason in TOOL_REASONS
    return attempt.stalled is not None or cut_nothing_harmlessly(attempt, target, force_limit_n)


def combine(first: CutAttempt, again: CutAttempt) -> CutAttempt:
    """One record for a target tried with one tool and then another (``again``, its ``tool`` set): an executed
    first try merges with the second (:func:`vinebench.cut_targets.merge_retry`: both approaches are judged);
    a refused one gives way to an executed second; two refusals keep the first, with the second tool's
    reason in ``retry``."""
    if first.executed:
        if not again.executed:
            return dataclasses.replace(first, retry=f"refused with {again.tool}: {again.reason}: {again.detail or ''}")
        why = first.stalled or first.withheld or "closed without cutting"
        return dataclasses.replace(merge_retry(first, again), retry=f"with {first.tool}: {why}")
    if again.executed:
        return dataclasses.replace(again, retry=f"refused with {first.tool}: {first.reason}: {first.detail or ''}")
    return dataclasses.replace(first, retry=f"refused with {again.tool}: {again.reason}: {again.detail or ''}")


__all__ = ["TOOL_CHANGE_S", "TOOL_REASONS", "combine", "for_another_tool"]
