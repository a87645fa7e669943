"""Does a MuJoCo C world's step depend on which scratch MjData it lands in (state not in
STATE_FIELDS)? Steps 4 pick_place worlds with contacts as one batch of 4 and as 4 batches of 1
(fresh CPhysics each), many control steps, and compares every output bit for bit."""
import mujoco
import numpy as np

from envs.tasks import get_task
from rgbs_jax.sim import cphysics
from rgbs_jax.sim import env as env_lib
from rgbs_jax.sim import model as model_lib

cfg = env_lib.EnvConfig(task="pick_place", num_worlds=4, render=False)
m = model_lib.load_model(get_task("pick_place"))
m.opt.timestep = cfg.physics_dt
d = mujoco.MjData(m)
ins = tuple(k for k in cphysics.STATE_FIELDS if k == "time" or np.size(getattr(d, k)))
cp_batch, cp_single = cphysics.CPhysics(m), cphysics.CPhysics(m)
outs = tuple(k for k in cp_batch._out_names if k == "time" or np.size(getattr(d, k)))
shapes = {k: (np.shape(getattr(d, k)) if k != "time" else ()) for k in outs}
home = model_lib.home_qpos(m)
rng = np.random.default_rng(0)
state = {k: np.stack([np.asarray(getattr(d, k) if k != "time" else d.time, np.float32)] * 4) for k in ins}
state["qpos"][:] = home
lo, hi = m.actuator_ctrlrange[:, 0], m.actuator_ctrlrange[:, 1]
worst, ncon = 0.0, []
for t in range(60):
    ctrl = np.clip(home[:m.nu] + rng.normal(0, 0.6, (4, m.nu)), lo, hi).astype(np.float32)
    state["ctrl"] = ctrl
    args = [state[k] for k in ins]
    a = cp_batch.host_step(cfg.substeps, ins, outs, shapes, *args)
    b = [cp_single.host_step(cfg.substeps, ins, outs, shapes, *[x[w:w + 1] for x in args]) for w in (3, 1, 0, 2)]
    b = [np.concatenate([b[(3, 1, 0, 2).index(w)][i] for w in range(4)]) for i in range(len(a))]
    for k, x, y in zip(outs + ("status",), a, b):
        diff = float(np.max(np.abs(x.astype(np.float64) - y))) if x.size else 0.0
        worst = max(worst, diff)
        if diff:
            print("step", t, k, diff)
    state.update({k: v for k, v in zip(outs, a) if k in ins})
    dd = cp_batch._free[0][0]
    ncon.append(int(dd.ncon))
print("max |batch of 4 - batches of 1| over 60 control steps, all outputs:", worst,
      "contacts of world 0 in the last 10 steps:", ncon[-10:], "max", max(ncon))
