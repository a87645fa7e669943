import sys, numpy as np
d = np.load(sys.argv[1])
cube, tact, succ, act = d["cube"], d["tact"], d["succ"], d["action"]  # (T, W, ...)
T, W = succ.shape
z0 = cube[0, :, 2]
for w in range(W):
    z = cube[:, w, 2]
    touch = tact[:, w] > 0.05
    ft = int(np.argmax(touch)) if touch.any() else -1
    lift = z > z0[w] + 0.03
    fl = int(np.argmax(lift)) if lift.any() else -1
    fs = int(np.argmax(succ[:, w])) if succ[:, w].any() else -1
    # touch episodes: count contact onsets
    on = int(np.sum(np.diff(touch.astype(int)) == 1))
    moved = np.linalg.norm(cube[-1, w, :2] - cube[0, w, :2])
    print(f"w{w:2d} idx{d['idx'][w]:3d} init({d['init'][w][0]:.3f},{d['init'][w][1]:+.3f}) first_touch {ft:4d} "
          f"onsets {on:2d} first_lift {fl:4d} maxz {z.max()-z0[w]:+.3f} success {fs:4d} final {cube[-1,w,0]:.3f},{cube[-1,w,1]:+.3f},{cube[-1,w,2]:.3f} moved {moved:.3f}")
print("success", succ[-1].mean(), "lifted", np.mean((cube[:, :, 2] > z0 + 0.03).any(0)), "touched", np.mean((tact > 0.05).any(0)))
# phase of the failure (per condition if the trace holds several)
conds = d["cond"] if "cond" in d.files else np.array(["normal"] * W)
for c in dict.fromkeys(conds):
    cat = {"success": 0, "timeout_carrying": 0, "lifted_dropped": 0, "never_lifted_pushed": 0, "never_lifted_stalled": 0}
    for w in np.where(conds == c)[0]:
        z = cube[:, w, 2] - z0[w]
        if succ[-1, w]:
            cat["success"] += 1
        elif (z > 0.03).any():
            cat["timeout_carrying" if z[-1] > 0.03 else "lifted_dropped"] += 1
        else:
            moved = np.linalg.norm(cube[-1, w, :2] - cube[0, w, :2])
            cat["never_lifted_pushed" if moved > 0.02 else "never_lifted_stalled"] += 1
    print(c, f"(steps {T})", cat)
