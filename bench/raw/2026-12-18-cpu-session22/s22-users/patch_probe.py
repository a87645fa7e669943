"""Replace the converted MaxPool (4-D kernel, refused by onnxruntime) by a 2-D MaxPool between
transposes, to see whether anything after it fails in onnxruntime (a probe, not the fix)."""
import sys, numpy as np, onnx
from onnx import helper
m = onnx.load(sys.argv[1])
g = m.graph
nodes = list(g.node)
for i, n in enumerate(nodes):
    if n.op_type == "MaxPool":
        x, y = n.input[0], n.output[0]   # (1, 1, N, H, W, C)
        pre = [helper.make_node("Squeeze", [x, "probe_axes01"], ["probe_sq"]),
               helper.make_node("Transpose", ["probe_sq"], ["probe_nchw"], perm=[0, 3, 1, 2]),
               helper.make_node("MaxPool", ["probe_nchw"], ["probe_pool"], kernel_shape=[3, 3], strides=[2, 2], pads=[1, 1, 1, 1]),
               helper.make_node("Transpose", ["probe_pool"], ["probe_nhwc"], perm=[0, 2, 3, 1]),
               helper.make_node("Unsqueeze", ["probe_nhwc", "probe_axes01"], [y])]
        g.initializer.append(onnx.numpy_helper.from_array(np.array([0, 1], np.int64), "probe_axes01"))
        del g.node[i]
        for k, p in enumerate(pre):
            g.node.insert(i + k, p)
        break
onnx.save(m, sys.argv[2])
print("patched")
