"""Step 7 of the method: the answer — ranked pre-grasps, every rejected hypothesis with the
filter and the reason, per-stage counts, the boxes and the decomposition's steps, and, when
nothing is left (or the fallback answered), an explanation with the numbers that decided it.
"""

from __future__ import annotations

import numpy as np
from pydantic import TypeAdapter

from boxgrasp.box import FACE_NAMES
from boxgrasp.decompose import Decomposition, Part
from boxgrasp.filters import (
    ORDER,
    STANDOFF_FRACTIONS,
    Context,
    Selection,
    Verdict,
    cone_angles,
    lowest_point,
    obstacle_hits,
    view_cos,
)
from boxgrasp.hypotheses import Hypotheses
from boxgrasp.quality import taught_with
from boxgrasp.ranking import Ranked, Scored, version
from boxgrasp.schema import (
    BoxOut,
    Plan,
    PlanRequest,
    Pregrasp,
    Rejection,
    Stage,
    StepOut,
)
from boxgrasp.version import __version__

_REJECTIONS = TypeAdapter(list[Rejection])
_PREGRASPS = TypeAdapter(list[Pregrasp])


def plan(h: Hypotheses, verdicts: dict[str, Verdict], selection: Selection, scored: Scored,
         ranked: Ranked, *, parts: list[Part], whole: int | None, parents: np.ndarray,
         decomposition: Decomposition, ctx: Context, request: PlanRequest,
         counts: dict[str, int], filter_ms: dict[str, float], timings: dict[str, float],
         scene: dict | None = None) -> Plan:
    """The :class:`~boxgrasp.schema.Plan` of one object."""
    stages = [Stage(name=name, kept=kept, removed=removed, ms=filter_ms.get(name, 0.0))
              for name, kept, removed in selection.stages]
    explanation = None
    if not selection.kept.any():
        explanation = explain(h, selection, ctx, request.criterion())
    elif scored.relaxed is not None:
        which = (f"box {scored.relaxed[0]}'s" if len(scored.relaxed) == 1
                 else f"those of boxes {', '.join(map(str, scored.relaxed))}")
        explanation = (f"no hypothesis of any box reaches the force-closure probability "
                       f"{request.filters.quality.min_force_closure:.2f}; filters.quality."
                       f"fallback ranks {which} without the threshold (see each "
                       "pre-grasp's scores.force_closure)")
    pregrasps = _pregrasps(h, ranked)
    rule = "none"
    if pregrasps and scored.model is not None and request.filters.quality.enabled:
        rule = "fallback" if scored.relaxed is not None else "threshold"
    answer = Plan(
        pregrasps=pregrasps,
        quality_rule=rule,
        scene=scene,
        rejected=rejections(h, verdicts, selection, request),
        stages=stages,
        explanation=explanation,
        boxes=[BoxOut(id=i, center=p.box.center.tolist(), rotation=p.box.rotation.tolist(),
                      extents=p.box.extents.tolist(), volume=p.box.volume, points=p.count,
                      whole=i == whole, parent=None if parents[i] < 0 else int(parents[i]))
               for i, p in enumerate(parts)],
        decomposition=[StepOut(step=s.index, node=s.node, points=s.points, code=s.code,
                               accepted=s.accepted, gain=s.gain,
                               lookahead_gain=s.lookahead_gain, children=list(s.children),
                               dropped=s.dropped, reason=s.reason)
                       for s in decomposition.steps],
        points={**counts, "dropped_as_noise": len(decomposition.dropped)},
        timings=timings,
        versions={"boxgrasp": __version__, "model": version(scored.model),
                  "model_taught_with": (taught_with(request.hand.type) or "none")
                  if scored.model is not None else "none"},
    )
    answer._features = ranked.rows
    answer._context = ranked.context
    return answer


def rejections(h: Hypotheses, verdicts: dict[str, Verdict], selection: Selection,
               request: PlanRequest) -> list[Rejection]:
    """Every hypothesis the selection removed: the filter it is blamed on, its code and
    reason, and the later filters that would have removed it too."""
    criterion = request.criterion()
    chosen, order_text = selection.chosen, ""
    what = f"box {chosen}" if isinstance(criterion, int) else f"the {criterion} box"
    fallen = selection.order[:selection.order.index(chosen)]
    if fallen:
        order_text = (f" (boxes {', '.join(map(str, fallen))} come first but keep no "
                      "hypothesis)")
    later = ORDER[1:]
    blamed = np.flatnonzero(selection.blame != "")
    # Python lists, not numpy scalars, in the per-rejection loop; each filter's removals as a
    # bit of one int per hypothesis, the later filters listed once per pattern.
    bits = (np.array([verdicts[n].removed[blamed] for n in later]).T
            << np.arange(len(later))).sum(axis=1).tolist() if len(blamed) else []
    boxes, degrees = h.box.tolist(), h.orientation_deg.astype(int).tolist()
    preshapes, faces = h.preshape.tolist(), [FACE_NAMES[f] for f in h.face.tolist()]
    listed: dict[tuple[int, str], list[str]] = {}
    rejected = []
    names = selection.blame[blamed].tolist()
    # Each filter's codes and reasons looked up once, not per rejection.
    sources = {name: (verdicts[name].codes, verdicts[name].reasons.text)
               for name in set(names) if name != "task"}
    task_text = f" is not the task's box: {request.task} uses {what}, box {chosen}{order_text}"
    for i, pattern, name in zip(blamed.tolist(), bits, names, strict=True):
        also = listed.get((pattern, name))
        if also is None:
            also = listed[pattern, name] = [n for k, n in enumerate(later)
                                            if pattern >> k & 1 and n != name]
        if name == "task":
            code, reason = "not_task_box", f"box {boxes[i]}{task_text}"
        else:
            codes, text = sources[name]
            code, reason = codes[i], text(i)
        rejected.append({"hypothesis": i, "box": boxes[i], "face": faces[i],
                         "orientation_deg": degrees[i], "preshape": preshapes[i],
                         "filter": name, "code": code, "reason": reason, "also": also})
    # One validation call for the whole list: pydantic-core loops in Rust (and gives each
    # rejection its own copy of a shared `also` list).
    return _REJECTIONS.validate_python(rejected)


def explain(h: Hypotheses, selection: Selection, ctx: Context, criterion) -> str:
    """Which filter removed the last candidates, and the smallest change that would keep one."""
    last = next(name for name, kept, removed in reversed(selection.stages) if removed and
                (name == "task" or kept == 0))
    if last == "task":
        return "the decomposition has no box to grasp"
    seen = selection.seen[last]
    box = selection.chosen
    head = (f"no pre-grasp left: the {last} filter removed the last {len(seen)} hypotheses of "
            f"box {box}, and no other box keeps any")
    s = ctx.settings
    if last == "size":
        need = h.width[seen] + 2 * s.size.min_clearance
        hint = (f"the smallest required opening is {need.min():.3f} m (with "
                f"{s.size.min_clearance:.3f} m clearance each side at least); the hand opens "
                f"{ctx.hand.max_opening:.3f} m")
    elif last in ("occlusion", "blocking"):
        hint = (f"every remaining face or finger contact is covered by more than "
                f"{s.occlusion.max_covered:.0%}; raise filters.occlusion.max_covered or disable "
                f"filters.{last}")
    elif last == "visibility":
        cos = view_cos(h, ctx)["camera"][seen]
        hint = (f"the face most turned to the camera is at "
                f"{np.degrees(np.arccos(np.clip(cos.max(), -1, 1))):.0f}°; it must be below "
                f"{np.degrees(np.arccos(s.visibility.min_cos)):.0f}°")
    elif last == "support":
        upward = h.approach[seen] @ ctx.up
        level = seen[upward <= s.support.max_upward_cos + 1e-9]
        if len(level):
            lowest = lowest_point(*(part[level] for part in ctx.hand_parts(h)), ctx.up)
            floor = ctx.support_height + s.support.clearance
            hint = (f"every remaining approach comes from below the support plane or puts the "
                    f"hand under it: the least by {float((floor - lowest).min()):.3f} m (a "
                    f"fingertip {s.support.clearance:.3f} m above the plane at "
                    f"{ctx.support_height:.3f} m along `up`)")
            hint += _too_wide_from_above(h, selection, ctx, box) or (
                "; check `up` and filters.support.height")
        else:
            hint = (f"every remaining approach points upward, from below the support plane "
                    f"(the least by {np.degrees(np.arcsin(np.clip(upward.min(), -1, 1))):.0f}°)")
    elif last == "quality":
        hint = (f"the learned model gives every remaining hypothesis a force-closure "
                f"probability below {s.quality.min_force_closure:.2f}; lower "
                "filters.quality.min_force_closure or disable filters.quality")
    elif last == "approach_cone":
        closest = cone_angles(h.approach[seen], ctx).min()
        hint = (f"the closest approach is {closest:.0f}° from the cone axis; the cone allows "
                f"{s.approach_cone.max_angle_deg:.0f}°")
    else:
        grips = ctx.grip[seen] if ctx.grip is not None else np.zeros(0)
        most = f" (the most any grips is {np.nanmax(grips):.3f} m)" if (
            len(grips) and np.isfinite(grips).any()) else ""
        hint = (f"the hand runs into the object before it grips, or into another object, at "
                f"every remaining pose{most}; a smaller hand or filters.collision.clearance "
                "would change that")
        blocked = (obstacle_hits(h, seen, ctx).any(axis=(1, 2)) if ctx.obstacles
                   else np.zeros(len(seen), dtype=bool))
        if blocked.any():
            # Another object's box (a shelf over the object) is the cause for these: say so.
            way = np.linalg.norm(h.position[seen[blocked]] - h.standoff[seen[blocked]], axis=1)
            hint = (f"{int(blocked.sum())} of them would meet another object's box (the "
                    f"request's scene_boxes or another object the camera sees) at the grasp or "
                    f"on the way in from the stand-off, even withdrawn or with the stand-off "
                    f"brought in to {STANDOFF_FRACTIONS[-1] * way.min():.3f} m"
                    + (f"; the other {int((~blocked).sum())} run into the object before they "
                       f"grip{most}" if (~blocked).any() else ""))
    return f"{head}; {hint}"


#: An approach within this angle (degrees) of straight down along ``up`` comes "from above"
#: for :func:`_too_wide_from_above`.
FROM_ABOVE_DEG = 45.0


def _too_wide_from_above(h: Hypotheses, selection: Selection, ctx: Context, box: int) -> str:
    """For a plan the support filter emptied: when the size filter had removed every
    hypothesis of ``box`` that comes from above, why — the object is wider than the hand
    from above and too low for a hand from the side (a book or a tray lying flat) — with
    the least opening those needed and the box's height over the support; "" otherwise
    (then ``up`` or the support's height may be what is wrong)."""
    if ctx.up is None or ctx.support_height is None:
        return ""
    mine = h.box == box
    above = mine & (h.approach @ ctx.up <= -np.cos(np.radians(FROM_ABOVE_DEG)))
    if not above.any() or (selection.blame[above] != "size").any():
        return ""
    s = ctx.settings
    need = float((h.width[above] + 2 * s.size.min_clearance).min())
    corners = ctx.boxes[box].corners @ ctx.up
    high = float(corners.max() - ctx.support_height)
    return (f"; from above, the size filter removed every approach first: the least opening "
            f"they need is {need:.3f} m and the hand opens {ctx.hand.max_opening:.3f} m, and "
            f"the object rises {high:.3f} m over its support: wider than the hand from above, "
            f"and too low for a hand from the side to keep above the support")


def _pregrasps(h: Hypotheses, ranked: Ranked) -> list[Pregrasp]:
    """The ranked hypotheses as pre-grasps: each one's fields as Python values, taken from
    the arrays at once, then validated in one call (pydantic-core loops in Rust)."""
    chosen = ranked.hypotheses
    if not len(chosen):
        return []
    columns = {"box": h.box[chosen], "orientation_deg": h.orientation_deg[chosen].astype(int),
               "preshape": h.preshape[chosen], "position": h.position[chosen],
               "quaternion": h.quaternions(chosen), "approach": h.approach[chosen],
               "closing": h.closing[chosen], "width": h.width[chosen],
               "opening": h.opening[chosen], "target": h.target[chosen],
               "standoff": h.standoff[chosen]}
    values = {name: column.tolist() for name, column in columns.items()}
    faces = [FACE_NAMES[f] for f in h.face[chosen].tolist()]
    contacts = [[FACE_NAMES[f] for f in pair] for pair in h.contact[chosen].tolist()]
    scores = {name: score.astype(float).tolist() for name, score in ranked.scores.items()}
    return _PREGRASPS.validate_python([
        {"rank": rank, "hypothesis": i, "face": faces[rank], "contact_faces": contacts[rank],
         "scores": {name: score[rank] for name, score in scores.items()},
         **{name: column[rank] for name, column in values.items()}}
        for rank, i in enumerate(chosen.tolist())])
