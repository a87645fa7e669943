"""What the occluded evaluation hides, and when touch could tell: `python -m rgbs_jax.bench.occlusion`.

Tests the explanation of why RGB-S does not rescue occluded pick_place in our simulator
("saliency appears only once the hand touches the cube, so it cannot guide the reach";
docs/findings.md). For each of the task's evaluation states it runs a scripted expert (whose path
the policies imitate; `--expert`, default the perfect-aim one) on MuJoCo C physics, one world at a
time (`rgbs_jax.experts.mujoco_check`), and records per control step: whether the object's corners
(those of its box geoms) and its centre project inside each camera's occlusion rectangle (the one
`rgbs_jax.sim.env.occlusion_masks` blacks out, at the GPU preset's image size), and whether any
hand or arm geom touches the object (MuJoCo's contact list, standing in for the tactile model's
contacts, which need the hand within 2 mm of the object). Prints, over the states (all / inside
the demonstration range / outer ring): the step of first contact, the share of the steps before
it during which the whole object is hidden in both cameras, and whether it is hidden at the
start; `--json` keeps every state's numbers.

    python -m rgbs_jax.bench.occlusion [--task pick_place] [--image-size 96] [--states N] [--json F]
"""

from __future__ import annotations

import argparse
import json
import sys

import jax.numpy as jnp
import mujoco
import numpy as np

from envs.tasks.base import in_demo_range
from rgbs_jax.experts.mujoco_check import _jitted, make_host_expert, start_episode
from rgbs_jax.experts.rollout import episode_keys
from rgbs_jax.saliency import mujoco_camera_params, project_points
from rgbs_jax.sim.env import CONTROL_HZ, occlusion_masks


def object_points(m, d, body: int) -> np.ndarray:
    """(P + 1, 3), world frame: the 8 corners of each of the body's collision box geoms (the
    centre of any other geom), then the body's centre."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    pts = []
    for g in np.flatnonzero((m.geom_bodyid == body) & (m.geom_contype | m.geom_conaffinity > 0)):
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
            pts.append(d.geom_xpos[g] + (signs * m.geom_size[g]) @ d.geom_xmat[g].reshape(3, 3).T)
        else:
            pts.append(d.geom_xpos[g][None])
    return np.concatenate(pts + [d.xpos[body][None]])


def touching(m, d, body: int) -> bool:
    """Any contact between the body and a robot geom (not the world's table, floor, fiducial)."""
    for i in range(d.ncon):
        b1, b2 = m.geom_bodyid[d.contact[i].geom1], m.geom_bodyid[d.contact[i].geom2]
        if body in (b1, b2):
            other = b2 if b1 == body else b1
            if other != 0:
                return True
    return False


def probe_state(env, expert, index: int, init, image_size: int, masks, cams, num_steps: int):
    m, spec = env.mj_model, env.task
    body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, spec.object_body)
    d = start_episode(env, init)
    _, k_expert = episode_keys(index)
    act, init_fn = _jitted(expert, "act_from"), _jitted(expert, "init_from")  # compiled once
    es = init_fn(k_expert, jnp.asarray(d.qpos, jnp.float32), jnp.asarray(init, jnp.float32))
    substeps = int(round(1.0 / (CONTROL_HZ * m.opt.timestep)))
    hidden_all, hidden_centre, touch = [], [], []
    for _ in range(num_steps):
        pts = object_points(m, d, body)
        uv, _, valid = project_points(
            jnp.asarray(pts, jnp.float32)[None],
            cams.K[:, None],
            cams.R[:, None],
            cams.t[:, None],
            height=image_size,
            width=image_size,
        )
        uv, valid = np.asarray(uv)[:, 0], np.asarray(valid)[:, 0]  # (C, P + 1, 2), (C, P + 1)
        px = np.clip(np.round(uv).astype(int), 0, image_size - 1)
        inside = np.stack([masks[c][px[c, :, 1], px[c, :, 0]] & valid[c] for c in range(len(masks))])
        hidden_all.append(bool(inside[:, :-1].all()))  # every corner inside the rectangle, both cameras
        hidden_centre.append(bool(inside[:, -1].all()))
        touch.append(touching(m, d, body))
        es, a = act(es, jnp.asarray(d.qpos, jnp.float32))
        d.ctrl[:] = np.asarray(a)
        for _ in range(substeps):
            mujoco.mj_step(m, d)
    touch = np.array(touch)
    first = int(np.argmax(touch)) if touch.any() else -1
    before = slice(0, first if first >= 0 else num_steps)
    return {
        "index": index,
        "init": [float(v) for v in init],
        "first_contact_step": first,
        "hidden_at_start": hidden_all[0],
        "centre_hidden_at_start": hidden_centre[0],
        "hidden_share_before_contact": float(np.mean(hidden_all[before])) if first != 0 else None,
        "centre_hidden_share_before_contact": float(np.mean(hidden_centre[before])) if first != 0 else None,
        "success": bool(spec.success(jnp.asarray(d.qpos), None)),
    }


def summary(rows: list[dict], inside) -> list[dict]:
    """Per group of states ("all", "demo range", "outer ring"; empty groups left out): n, the
    shares hidden at the start (whole object, centre), the mean share of the reach hidden (over the
    states touched after step 0), the first-contact steps' median / min / max (None if never
    touched) and the expert's success rate."""
    inside = np.asarray(inside, bool)
    out = []
    for name, sel in (("all", np.ones(len(rows), bool)), ("demo range", inside), ("outer ring", ~inside)):
        r = [x for x, s in zip(rows, sel) if s]
        if not r:
            continue
        fc = np.array([x["first_contact_step"] for x in r])
        share = [x["hidden_share_before_contact"] for x in r if x["hidden_share_before_contact"] is not None]
        touched = fc[fc >= 0]
        out.append(
            {
                "states": name,
                "n": len(r),
                "hidden_at_start": float(np.mean([x["hidden_at_start"] for x in r])),
                "centre_hidden_at_start": float(np.mean([x["centre_hidden_at_start"] for x in r])),
                "hidden_share_of_reach": float(np.mean(share)) if share else None,
                "first_contact": (
                    {"median": int(np.median(touched)), "min": int(touched.min()), "max": int(touched.max())}
                    if len(touched)
                    else None
                ),
                "expert_success": float(np.mean([x["success"] for x in r])),
            }
        )
    return out


def summary_markdown(rows: list[dict], inside) -> str:
    """`summary` as a Markdown table."""

    def pct(v):
        return "-" if v is None else f"{v:.0%}"

    lines = [
        "| states | n | object fully hidden in both cameras at step 0 | its centre hidden at step 0 | "
        "share of the reach (steps before first contact) with the object fully hidden | first hand-object "
        "contact, step (median, range) | expert success |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for g in summary(rows, inside):
        fc = g["first_contact"]
        fc_txt = f"{fc['median']} ({fc['min']}-{fc['max']})" if fc else "never"
        lines.append(
            f"| {g['states']} | {g['n']} | {pct(g['hidden_at_start'])} | {pct(g['centre_hidden_at_start'])} | "
            f"{pct(g['hidden_share_of_reach'])} | {fc_txt} | {pct(g['expert_success'])} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="pick_place")
    p.add_argument("--image-size", type=int, default=96, help="the GPU preset's (default 96)")
    p.add_argument("--states", type=int, default=None, help="the first N evaluation states (default all)")
    p.add_argument("--steps", type=int, default=None, help="control steps per state (default: the task's episode)")
    p.add_argument("--expert", default="perfect", help="the scripted expert's kind (default: perfect)")
    p.add_argument("--json")
    a = p.parse_args(argv)
    for name in ("image_size", "states", "steps"):
        if getattr(a, name) is not None and getattr(a, name) < 1:
            raise SystemExit(f"--{name.replace('_', '-')} must be >= 1, got {getattr(a, name)}")
    env, expert = make_host_expert(a.task, a.expert)
    m, spec = env.mj_model, env.task
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    cams = mujoco_camera_params(
        d.cam_xpos.copy(), d.cam_xmat.copy(), m.cam_fovy.copy(), width=a.image_size, height=a.image_size
    )
    masks = occlusion_masks(cams, spec.focus_point, height=a.image_size, width=a.image_size)
    states = np.asarray(spec.eval_states)[: a.states]
    inside = in_demo_range(spec)[: a.states]
    steps = a.steps or spec.episode_steps
    rows = []
    for i, init in enumerate(states):
        rows.append(probe_state(env, expert, i, init, a.image_size, masks, cams, steps))
        rows[-1]["in_demo_range"] = bool(inside[i])
        print(
            f"state {i:3d} {tuple(round(float(v), 3) for v in init)}: first contact at step "
            f"{rows[-1]['first_contact_step']}, object hidden at start {rows[-1]['hidden_at_start']}, "
            f"hidden {rows[-1]['hidden_share_before_contact']} of the reach, expert success "
            f"{rows[-1]['success']}",
            flush=True,
        )
    print(
        f"\n{a.task}, {len(rows)} evaluation states, occlusion rectangles at {a.image_size} px, "
        f"{steps} control steps (20 Hz) per state:\n"
    )
    print(summary_markdown(rows, inside))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(
                {"task": a.task, "image_size": a.image_size, "expert": a.expert, "steps": steps, "rows": rows},
                f,
                indent=1,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
