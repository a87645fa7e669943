"""Subprocess driver of the sharding and SIGKILL tests (run as a script).

python rgbs_train_child.py shard  <tmp> <dataset>            -> prints max |EMA(1 dev) - EMA(4 dev)|
python rgbs_train_child.py train  <tmp> <dataset> <name> <steps> <save_every>
python rgbs_train_child.py eval_shard <tmp> <dataset>       -> BC-MLP rollouts on 1 vs 4 devices
"""

import json
import sys

import jax
import jax.numpy as jnp
import numpy as np
from rgbs_train_testutil import tiny_cfg

from rgbs_jax import checkpoint as ckpt
from rgbs_jax import train as T


def main():
    mode, tmp, dataset = sys.argv[1:4]
    if mode == "shard":
        devs = jax.devices()
        assert len(devs) == 4, devs
        out = {}
        for n in (1, 4):
            cfg = tiny_cfg(tmp, dataset, "train.steps=3", f"name=dev{n}", "train.batch_size=8")
            r = T.train(cfg, run_eval=False, export=False, progress=False, devices=devs[:n])
            out[n] = ckpt.load_policy(cfg.run_dir).variables
            out[f"loss{n}"] = r["loss"]
        a, b = (jax.tree_util.tree_leaves(out[n]) for n in (1, 4))
        d = np.concatenate([np.abs(np.asarray(x) - np.asarray(y)).ravel() for x, y in zip(a, b)])
        scale = max(float(np.max(np.abs(np.asarray(x)))) for x in a)
        print(
            json.dumps(
                {
                    "max_abs_diff": float(d.max()),
                    "frac_over_1e-5": float(np.mean(d > 1e-5)),
                    "size": int(d.size),
                    "scale": scale,
                    "lr": float(cfg.optim.lr),
                    "steps": cfg.train.steps,
                    "loss1": out["loss1"],
                    "loss4": out["loss4"],
                }
            )
        )
    elif mode == "train":
        name, steps, save_every = sys.argv[4], int(sys.argv[5]), int(sys.argv[6])
        cfg = tiny_cfg(
            tmp, dataset, f"train.steps={steps}", f"train.save_every={save_every}", "train.keep=2", name=name
        )
        r = T.train(cfg, run_eval=False, export=False, progress=False)
        print(json.dumps({"step": r["step"]}))
    elif mode == "eval_shard":
        # A deterministic head (BC-MLP) with fresh weights, 4 worlds (2 normal, 2 occluded) x 6
        # steps, render off (sharded rendering needs GPUs): same episodes on 1 and 4 devices.
        from rgbs_train_testutil import make_checkpoint

        from envs.tasks import get_task
        from rgbs_jax import evaluate as E
        from rgbs_jax.policy import Policy
        from rgbs_jax.sim import make_env, rollout

        devs = jax.devices()
        assert len(devs) == 4, devs
        cfg = tiny_cfg(tmp, dataset, head="bc_mlp", name="evshard")
        lp = ckpt.load_policy(make_checkpoint(cfg, dataset))
        init = np.asarray(get_task("pick_place").eval_states[:4], np.float32)
        occl = np.array([False, True, False, True])
        outs = {}
        for n in (1, 4):
            env = make_env("pick_place", num_worlds=4, image_size=cfg.data.image_size, render=False, devices=devs[:n])
            # worlds 0 and 2 are what the evaluator records below (the first episode of each
            # condition), so it reuses this rollout (`Evaluator.add_rollout`)
            run = E.make_rollout(
                env, Policy(lp.policy_config), cfg, lp.normalizer, 6, record_worlds=(0, 2), video_every=2
            )
            outs[n] = jax.device_get(run(lp.variables, init, occl, jax.random.PRNGKey(0)))
            evaluator = E.Evaluator.for_policies([lp], env=env)
            evaluator.add_rollout(run)
            (res,) = evaluator.run([lp], E.EvalRequest(episodes=2, steps=6, videos=1, video_every=2), progress=False)
            assert [cr.rollout for cr in evaluator.rollouts] == [run]
            outs[f"success{n}"] = [e["success"] for e in res.episodes]

            # the env's own batched helpers and `rollout` (records time-major) on the same env
            def pol(st, t):
                return jnp.broadcast_to(env.qpos_home[:22].at[0].add(0.1 * t), (st.step.shape[0], 22))

            s0 = env.batch_reset_to(init, occl)
            s1, recs = jax.jit(lambda st: rollout(env, st, pol, 3, record=lambda st: st.data.qpos))(s0)
            s2 = env.batch_step(s1, jnp.broadcast_to(env.qpos_home[:22], (4, 22)))
            outs[f"env{n}"] = jax.device_get((recs, s2.data.qpos, s2.obs["tactile"]))
            # open loop: the 1-device rollout's first actions held for 6 steps (the same numbers on
            # both envs), records of qpos, saliency maps and tactile readings per step
            held = jnp.asarray(outs[1]["first_chunk"][:, 0])
            s, opened = s0, []
            for _ in range(6):
                s = env.batch_step(s, held)
                opened.append(jax.device_get((s.data.qpos, s.obs["saliency"], s.obs["tactile"])))
            outs[f"open{n}"] = [np.stack(r) for r in zip(*opened)]
        try:
            make_env("pick_place", num_worlds=4, image_size=16, tactile=False, devices=devs)
            refused = ""
        except ValueError as e:
            refused = str(e)
        a, b = outs[1], outs[4]
        diffs = {
            k: float(np.max(np.abs(np.asarray(x, np.float64) - np.asarray(y, np.float64))))
            for k, x, y in [
                ("final_qpos", a["final_qpos"], b["final_qpos"]),
                ("saliency_frames", a["saliency"], b["saliency"]),
                *[(f"env_{i}", x, y) for i, (x, y) in enumerate(zip(outs["env1"], outs["env4"]))],
                *[(f"first_{k}", a["first_obs"][k], b["first_obs"][k]) for k in a["first_obs"]],
                ("first_chunk", a["first_chunk"], b["first_chunk"]),
                *[
                    (f"open_{k}", x, y)
                    for k, x, y in zip(("qpos", "saliency", "tactile"), outs["open1"], outs["open4"])
                ],
            ]
        }
        frames_differing = float(np.mean(a["saliency"] != b["saliency"]))
        open_saliency_max = float(np.max(outs["open1"][1]))
        moved = float(np.max(np.abs(a["final_qpos"][:, :22] - a["first_obs"]["proprio"])))
        print(
            json.dumps(
                {
                    "diffs": diffs,
                    "shapes": [list(b["saliency"].shape), list(b["final_qpos"].shape), list(outs["env4"][0].shape)],
                    "success_equal": outs["success1"] == outs["success4"],
                    "saliency_frames_differing": frames_differing,
                    "saliency_frames_max": int(np.max(a["saliency"])),
                    "open_saliency_max": open_saliency_max,
                    "render_refused": refused,
                    "moved": moved,
                    "error": [int(x) for x in b["error"]],
                }
            )
        )
    else:
        raise SystemExit(f"unknown mode {mode!r}")


if __name__ == "__main__":
    main()
