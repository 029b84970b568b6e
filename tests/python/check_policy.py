"""An independent check of a dexlink policy file with the official safetensors reader and
numpy (none of it written here): the file opens, holds the documented tensors, and the
network they describe gives, for each input of a case file, the output dexlink's own
evaluator gave.

    target/pyenv/bin/python tests/python/check_policy.py POLICY.safetensors CASES.json

CASES.json: {"inputs": [[...], ...], "outputs": [[...], ...]} (raw inputs, joint angle
commands in rad). The network: y = y_mean + y_std * net((x - x_mean) / x_std), net the
layers.{0,2,4,...} Linear layers (weight out x in) with ReLU between them, as a PyTorch
nn.Sequential of Linear and ReLU names them.

Prints one JSON object: the layer shapes, lags, clock, the largest absolute difference;
exits non-zero on the first failure.
"""

import json
import sys

import numpy as np
from safetensors.numpy import load_file


def main():
    path, cases = sys.argv[1], sys.argv[2]
    t = load_file(path)
    for name in ("norm.x_mean", "norm.x_std", "norm.y_mean", "norm.y_std",
                 "config.lags", "config.clock", "config.frame_len"):
        assert name in t, f"no tensor {name}: {sorted(t)}"
    layers = []
    k = 0
    while f"layers.{k}.weight" in t:
        w, b = t[f"layers.{k}.weight"], t[f"layers.{k}.bias"]
        assert w.dtype == np.float32 and b.dtype == np.float32, (w.dtype, b.dtype)
        assert w.shape[0] == b.shape[0], (w.shape, b.shape)
        layers.append((w, b))
        k += 2
    assert layers, "no layers"
    lags = [int(x) for x in t["config.lags"]]
    clock = int(t["config.clock"][0]) == 1
    d = len(lags) * int(t["config.frame_len"][0]) + (1 if clock else 0)
    assert layers[0][0].shape[1] == d, (layers[0][0].shape, d)
    for (w0, _), (w1, _) in zip(layers, layers[1:]):
        assert w1.shape[1] == w0.shape[0], "layers do not chain"
    c = json.load(open(cases))
    worst = 0.0
    for x, want in zip(c["inputs"], c["outputs"]):
        x = np.asarray(x, dtype=np.float32)
        h = (x - t["norm.x_mean"]) / t["norm.x_std"]
        for i, (w, b) in enumerate(layers):
            h = w @ h + b
            if i + 1 < len(layers):
                h = np.maximum(h, 0.0)
        y = t["norm.y_mean"] + t["norm.y_std"] * h
        diff = float(np.max(np.abs(y - np.asarray(want, dtype=np.float32))))
        assert diff < 1e-4, f"output differs by {diff}: {y} vs {want}"
        worst = max(worst, diff)
    print(json.dumps({
        "layers": [list(w.shape) for w, _ in layers],
        "lags": lags,
        "clock": clock,
        "cases": len(c["inputs"]),
        "max_abs_diff": worst,
    }))


if __name__ == "__main__":
    main()
