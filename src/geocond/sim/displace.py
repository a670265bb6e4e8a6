"""Physical object displacement (Sec. 3.4).

After ``env.reset`` (i.e. after settling), :func:`displace_object` moves the manipulated
object by ``d_cm`` in the table plane. The paper uses "a deterministic per-episode diagonal
direction"; where that diagonal is blocked, further directions are tried in a fixed order,
:func:`directions` (16 directions evenly covering the circle, in three rings):

* attempts 1-4, the diagonals: ``DIAGONALS[(episode_index + k) % 4]``, k = 0..3, with
  ``DIAGONALS = ((+1,+1), (-1,+1), (-1,-1), (+1,-1)) / sqrt(2)`` (world x, y; 45, 135, 225,
  315 degrees), the paper's directions: tried first, in this order, so a placement a diagonal
  accepts is exactly the one the diagonals alone make (the further rings never change it);
* attempts 5-8, the axes: ``AXES[(episode_index + k) % 4]``, ``AXES = (+x, +y, -x, -y)``
  (0, 90, 180, 270 degrees);
* attempts 9-16, the directions between them: ``BETWEEN[(episode_index + k) % 8]``,
  ``BETWEEN[j]`` at 22.5 + 45 j degrees.

Each ring starts at the episode's own index, as the diagonals do, so the fallback directions
are spread over the episodes instead of all falling on the same one.

One attempt: add (dx, dy) to the x/y of the object's free-joint qpos, zero its qvel,
``sim.forward()``, refresh observables, then check for interpenetration: any contact between a
geom of the object and a geom of another body with distance < -1 mm that was not already
present before the move counts as a collision. A colliding attempt is undone (the full sim
state is restored) and the next direction is tried. A clean placement is then settled with
``settle_steps`` no-op steps (not counted in ``env.t``) and the achieved planar displacement is
measured; if it deviates from the request by more than ``tolerance_m`` (the object slid or
was ejected) the attempt is also undone and the next direction tried. If all 16 fail, the
scene is left undisplaced and the episode is recorded ``valid=False`` with one reason per
direction (the rollout records it as a failure without a rollout; the analysis leaves it out
of n and of the distance means and counts it per cell as ``invalid_placements``). In
LIBERO-Spatial task 4 the bowl stands in a drawer, and no direction leaves it a clean 10 cm
placement (docs/design.md, "Choices the paper leaves open").

The 0 cm control gets the same ``settle_steps`` no-op steps as a displaced placement, so every
shift of the layout diagnostic starts its rollout after the same settling.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from geocond.actions import NOOP_ACTION

DIAGONALS = tuple(np.array(d, dtype=np.float64) / np.sqrt(2.0) for d in ((1, 1), (-1, 1), (-1, -1), (1, -1)))
AXES = tuple(np.array(d, dtype=np.float64) for d in ((1, 0), (0, 1), (-1, 0), (0, -1)))
BETWEEN = tuple(np.array([np.cos(a), np.sin(a)]) for a in np.deg2rad(22.5 + 45.0 * np.arange(8)))
RINGS = (DIAGONALS, AXES, BETWEEN)  # tried in this order, each from the episode's own index
PENETRATION_M = -0.001


def directions(episode_index: int) -> list[np.ndarray]:
    """The unit directions (world x, y) a displacement tries, in order (module docstring)."""
    e = int(episode_index)
    return [ring[(e + k) % len(ring)] for ring in RINGS for k in range(len(ring))]


@dataclass
class Displacement:
    requested_cm: float
    direction: tuple[float, float]
    achieved_m: float
    valid: bool
    attempts: int
    achieved_xy_m: tuple[float, float] = (0.0, 0.0)
    reasons: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {
            "requested_cm": self.requested_cm,
            "direction": list(self.direction),
            "achieved_m": self.achieved_m,
            "achieved_xy_m": list(self.achieved_xy_m),
            "valid": self.valid,
            "attempts": self.attempts,
            "reasons": list(self.reasons),
        }


def _penetrations(sim, root: int) -> set[tuple[int, int]]:
    """(geom of object, other geom) pairs with contact distance < PENETRATION_M."""
    m, d = sim.model, sim.data
    rootid, bodyid = m.body_rootid, m.geom_bodyid
    out = set()
    for i in range(d.ncon):
        c = d.contact[i]
        if c.dist >= PENETRATION_M:
            continue
        r1, r2 = rootid[bodyid[c.geom1]], rootid[bodyid[c.geom2]]
        if (r1 == root) != (r2 == root):
            out.add((c.geom1, c.geom2) if r1 == root else (c.geom2, c.geom1))
    return out


def _settle(env, steps: int) -> None:
    for _ in range(steps):
        env._ctl.step(NOOP_ACTION)


def displace_object(
    env,
    d_cm: float,
    episode_index: int,
    *,
    settle_steps: int = 5,
    tolerance_m: float = 0.01,
    object_name: str | None = None,
) -> Displacement:
    """Displace ``env``'s manipulated object (see module docstring); returns what happened."""
    sim = env.sim
    name = object_name or env.obj_name
    joint = env.object_joint(name)
    body = env.raw.obj_body_id[name]
    root = int(sim.model.body_rootid[body])
    qadr = sim.model.get_joint_qpos_addr(joint)[0]
    vadr = sim.model.get_joint_qvel_addr(joint)[0]
    t_saved = env.t
    start_xy = np.array(sim.data.body_xpos[body][:2])
    if d_cm == 0:  # the control: no move, the same settling as a displaced placement
        _settle(env, settle_steps)
        env.t = t_saved
        drift = np.array(sim.data.body_xpos[body][:2]) - start_xy
        return Displacement(0.0, (0.0, 0.0), float(np.linalg.norm(drift)), True, 0,
                            achieved_xy_m=(float(drift[0]), float(drift[1])))
    saved = env.get_state()
    before = _penetrations(sim, root)
    reasons: list[str] = []
    d_m = float(d_cm) / 100.0
    order = directions(episode_index)
    for k, direction in enumerate(order):
        sim.data.qpos[qadr : qadr + 2] += d_m * direction
        sim.data.qvel[vadr : vadr + 6] = 0.0
        env.refresh()
        new = _penetrations(sim, root) - before
        if new:
            names = sorted({sim.model.body_id2name(sim.model.body_rootid[sim.model.geom_bodyid[g]]) for _, g in new})
            reasons.append(f"dir {tuple(np.round(direction, 3))}: penetrates {', '.join(names)}")
            env.set_state(saved, render=False)
            env.refresh()
            continue
        _settle(env, settle_steps)
        achieved = np.array(sim.data.body_xpos[body][:2]) - start_xy
        if np.linalg.norm(achieved - d_m * direction) > tolerance_m:
            reasons.append(
                f"dir {tuple(np.round(direction, 3))}: settled {np.round(achieved, 4).tolist()} m, "
                f"requested {np.round(d_m * direction, 4).tolist()} m"
            )
            env.set_state(saved, render=False)
            env.refresh()
            continue
        env.t = t_saved
        return Displacement(
            requested_cm=float(d_cm),
            direction=(float(direction[0]), float(direction[1])),
            achieved_m=float(np.linalg.norm(achieved)),
            valid=True,
            attempts=k + 1,
            achieved_xy_m=(float(achieved[0]), float(achieved[1])),
            reasons=reasons,
        )
    env.t = t_saved
    return Displacement(float(d_cm), (0.0, 0.0), 0.0, False, len(order), reasons=reasons)
