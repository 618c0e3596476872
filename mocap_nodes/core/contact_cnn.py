"""The contact/motion-state temporal 1D CNN in plain numpy: forward, backward, Adam, ONNX export.

Architecture (PhysCap Stage II, dissertation Sec. 3.4.2: "temporal convolutional layers with one
fully connected layer at the end", window of seven frames)::

    x (N, C, W)  ->  (x - mean) * inv_std         per-channel input normalisation
                 ->  Conv1d(C -> H, k=3) + ReLU    valid padding: W -> W-2
                 ->  Conv1d(H -> H, k=3) + ReLU    W-2 -> W-4
                 ->  Flatten (N, H (W-4))  ->  Linear -> 5 logits  ->  Sigmoid

Outputs, in this order: l_heel, l_forefoot, r_heel, r_forefoot contact probability and the
stationary probability. Trained with binary cross-entropy on logits by :func:`train`
(mini-batch Adam, Kingma & Ba 2015). A dependency-free numpy implementation is used because the
network is tiny (~15k parameters) and PyTorch would pull multi-GB wheels; :func:`gradient_check`
validates the hand-written backward pass. :func:`export_onnx` writes the same graph with
``onnx.helper`` (opset 13) for onnxruntime (``onnx`` is only needed to export).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np
from scipy.special import expit

from .errors import InputShapeError, ParameterError

KERNEL = 3
OUTPUT_NAMES = ("l_heel", "l_forefoot", "r_heel", "r_forefoot", "stationary")
ONNX_INPUT = "features"
ONNX_OUTPUT = "prob"


@dataclass
class ContactCNN:
    """Weights of the network (float64 while training; exported as float32).

    ``w1`` (H, C, 3), ``b1`` (H,), ``w2`` (H, H, 3), ``b2`` (H,), ``w3`` (O, H*(W-4)), ``b3`` (O,),
    ``mean``/``inv_std`` (C,) input normalisation, ``window`` W frames.
    """
    w1: np.ndarray
    b1: np.ndarray
    w2: np.ndarray
    b2: np.ndarray
    w3: np.ndarray
    b3: np.ndarray
    mean: np.ndarray
    inv_std: np.ndarray
    window: int

    PARAMS = ("w1", "b1", "w2", "b2", "w3", "b3")

    @classmethod
    def init(cls, in_channels: int, hidden: int = 32, window: int = 7, outputs: int = len(OUTPUT_NAMES),
             seed: int = 0) -> "ContactCNN":
        """He-initialised network; ``window`` must be >= 5 (two valid k=3 convolutions)."""
        if window < 2 * (KERNEL - 1) + 1:
            raise ParameterError(f"window: expected >= {2 * (KERNEL - 1) + 1}, got {window}")
        if in_channels < 1 or hidden < 1 or outputs < 1:
            raise ParameterError(f"channels must be >= 1, got in={in_channels} hidden={hidden} out={outputs}")
        rng = np.random.default_rng(seed)
        L2 = window - 2 * (KERNEL - 1)
        return cls(
            w1=rng.normal(0, np.sqrt(2.0 / (in_channels * KERNEL)), (hidden, in_channels, KERNEL)),
            b1=np.zeros(hidden),
            w2=rng.normal(0, np.sqrt(2.0 / (hidden * KERNEL)), (hidden, hidden, KERNEL)),
            b2=np.zeros(hidden),
            w3=rng.normal(0, np.sqrt(1.0 / (hidden * L2)), (outputs, hidden * L2)),
            b3=np.zeros(outputs),
            mean=np.zeros(in_channels), inv_std=np.ones(in_channels), window=int(window))

    @property
    def in_channels(self) -> int:
        return int(self.w1.shape[1])

    @property
    def num_parameters(self) -> int:
        return int(sum(getattr(self, p).size for p in self.PARAMS))

    def check_input(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, float)
        if x.ndim != 3 or x.shape[1:] != (self.in_channels, self.window):
            raise InputShapeError(f"features: expected shape (N, {self.in_channels}, {self.window}), got {x.shape}")
        return x

    # -- forward / backward ------------------------------------------------------------------
    def forward(self, x: np.ndarray, keep: bool = False):
        """Logits (N, O) of features ``x`` (N, C, W); with ``keep`` also the cache for backward."""
        x = self.check_input(x)
        xn = (x - self.mean[None, :, None]) * self.inv_std[None, :, None]
        p1 = _patches(xn)                                   # (N, L1, C*k)
        h1 = np.maximum(p1 @ self.w1.reshape(len(self.b1), -1).T + self.b1, 0.0)  # (N, L1, H)
        p2 = _patches(h1.transpose(0, 2, 1))                # (N, L2, H*k)
        h2 = np.maximum(p2 @ self.w2.reshape(len(self.b2), -1).T + self.b2, 0.0)  # (N, L2, H)
        f = h2.transpose(0, 2, 1).reshape(len(x), -1)       # (N, H*L2), index h*L2 + t (ONNX Flatten)
        logits = f @ self.w3.T + self.b3
        return (logits, (p1, h1, p2, h2, f)) if keep else logits

    def predict(self, x: np.ndarray) -> np.ndarray:
        """Probabilities (N, O) in [0, 1]."""
        return expit(self.forward(x))

    def loss_and_grads(self, x: np.ndarray, y: np.ndarray, weight: Optional[np.ndarray] = None,
                       l2: float = 0.0):
        """Mean weighted BCE-with-logits over (N, O) entries (+ ``l2`` ||w||^2) and its gradients."""
        logits, (p1, h1, p2, h2, f) = self.forward(x, keep=True)
        y = np.asarray(y, float)
        if y.shape != logits.shape:
            raise InputShapeError(f"labels: expected shape {logits.shape}, got {y.shape}")
        w = np.ones_like(y) if weight is None else np.broadcast_to(np.asarray(weight, float), y.shape)
        # BCE with logits, numerically stable: max(z,0) - z y + log(1 + exp(-|z|))
        per = np.maximum(logits, 0) - logits * y + np.log1p(np.exp(-np.abs(logits)))
        norm = float(w.size)
        loss = float(np.sum(w * per) / norm)
        g_logits = w * (expit(logits) - y) / norm        # (N, O)
        g = {"w3": g_logits.T @ f, "b3": g_logits.sum(0)}
        N, H, L2 = len(x), len(self.b2), h2.shape[1]
        g_h2 = (g_logits @ self.w3).reshape(N, H, L2).transpose(0, 2, 1) * (h2 > 0)  # (N, L2, H)
        g["w2"] = np.einsum("nlh,nlk->hk", g_h2, p2).reshape(self.w2.shape)
        g["b2"] = g_h2.sum((0, 1))
        g_p2 = g_h2 @ self.w2.reshape(H, -1)                 # (N, L2, H*k)
        g_h1 = _patches_backward(g_p2, h1.shape[1], H).transpose(0, 2, 1) * (h1 > 0)  # (N, L1, H)
        g["w1"] = np.einsum("nlh,nlk->hk", g_h1, p1).reshape(self.w1.shape)
        g["b1"] = g_h1.sum((0, 1))
        if l2 > 0:
            for p in ("w1", "w2", "w3"):
                loss += float(l2 * np.sum(getattr(self, p) ** 2))
                g[p] = g[p] + 2 * l2 * getattr(self, p)
        return loss, g

    @classmethod
    def from_onnx(cls, path) -> "ContactCNN":
        """Read the weights back from a model written by :meth:`export_onnx` (float32 -> float64)."""
        import onnx
        from onnx import numpy_helper
        w = {t.name: numpy_helper.to_array(t).astype(float) for t in onnx.load(str(path)).graph.initializer}
        missing = {"mean", "inv_std", *cls.PARAMS} - set(w)
        if missing:
            raise InputShapeError(f"contact model {path}: expected initializers {sorted(missing)}, not found")
        L2 = w["w3"].shape[1] // w["w2"].shape[0]
        return cls(w1=w["w1"], b1=w["b1"], w2=w["w2"], b2=w["b2"], w3=w["w3"], b3=w["b3"],
                   mean=w["mean"].reshape(-1), inv_std=w["inv_std"].reshape(-1), window=L2 + 2 * (KERNEL - 1))

    # -- export --------------------------------------------------------------------------------
    def export_onnx(self, path, metadata: Optional[dict] = None) -> Path:
        """Write the network (normalisation + convs + linear + sigmoid) as an ONNX model.

        Input ``features`` float32 (N, C, W); output ``prob`` float32 (N, 5). ``metadata``
        (str -> str) goes into the model's ``metadata_props``.
        """
        import onnx
        from onnx import TensorProto, helper, numpy_helper

        f32 = lambda a, n: numpy_helper.from_array(np.asarray(a, np.float32), n)  # noqa: E731
        inits = [f32(self.mean.reshape(1, -1, 1), "mean"), f32(self.inv_std.reshape(1, -1, 1), "inv_std"),
                 f32(self.w1, "w1"), f32(self.b1, "b1"), f32(self.w2, "w2"), f32(self.b2, "b2"),
                 f32(self.w3, "w3"), f32(self.b3, "b3")]
        nodes = [
            helper.make_node("Sub", [ONNX_INPUT, "mean"], ["xc"]),
            helper.make_node("Mul", ["xc", "inv_std"], ["xn"]),
            helper.make_node("Conv", ["xn", "w1", "b1"], ["c1"], kernel_shape=[KERNEL]),
            helper.make_node("Relu", ["c1"], ["h1"]),
            helper.make_node("Conv", ["h1", "w2", "b2"], ["c2"], kernel_shape=[KERNEL]),
            helper.make_node("Relu", ["c2"], ["h2"]),
            helper.make_node("Flatten", ["h2"], ["f"], axis=1),
            helper.make_node("Gemm", ["f", "w3", "b3"], ["logits"], transB=1),
            helper.make_node("Sigmoid", ["logits"], [ONNX_OUTPUT]),
        ]
        graph = helper.make_graph(
            nodes, "contact_cnn",
            [helper.make_tensor_value_info(ONNX_INPUT, TensorProto.FLOAT, ["N", self.in_channels, self.window])],
            [helper.make_tensor_value_info(ONNX_OUTPUT, TensorProto.FLOAT, ["N", len(self.b3)])],
            inits)
        model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)],
                                  producer_name="mocap_nodes.contact_cnn")
        model.ir_version = 8
        for k, v in (metadata or {}).items():
            model.metadata_props.add(key=str(k), value=str(v))
        onnx.checker.check_model(model)
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        onnx.save(model, str(path))
        return path


def _patches(x: np.ndarray) -> np.ndarray:
    """(N, C, L) -> (N, L-k+1, C*k) with index c*k + j = x[:, c, t + j] (cross-correlation)."""
    L = x.shape[2] - KERNEL + 1
    p = np.stack([x[:, :, j:j + L] for j in range(KERNEL)], axis=-1)   # (N, C, L, k)
    return p.transpose(0, 2, 1, 3).reshape(x.shape[0], L, -1)


def _patches_backward(g: np.ndarray, L_in: int, C: int) -> np.ndarray:
    """Adjoint of :func:`_patches`: (N, L, C*k) -> (N, C, L_in)."""
    N, L, _ = g.shape
    g = g.reshape(N, L, C, KERNEL)
    out = np.zeros((N, C, L_in))
    for j in range(KERNEL):
        out[:, :, j:j + L] += g[:, :, :, j].transpose(0, 2, 1)
    return out


def gradient_check(model: ContactCNN, x: np.ndarray, y: np.ndarray, eps: float = 1e-6,
                   samples: int = 20, seed: int = 0, l2: float = 1e-3) -> float:
    """Largest relative error between analytic and central-difference gradients (random entries)."""
    rng = np.random.default_rng(seed)
    _, g = model.loss_and_grads(x, y, l2=l2)
    worst = 0.0
    for name in ContactCNN.PARAMS:
        p = getattr(model, name)
        for _ in range(samples):
            i = tuple(rng.integers(0, s) for s in p.shape)
            old = p[i]
            p[i] = old + eps
            lp, _ = model.loss_and_grads(x, y, l2=l2)
            p[i] = old - eps
            lm, _ = model.loss_and_grads(x, y, l2=l2)
            p[i] = old
            num = (lp - lm) / (2 * eps)
            worst = max(worst, abs(num - g[name][i]) / max(1e-8, abs(num) + abs(g[name][i])))
    return worst


@dataclass
class TrainConfig:
    """Mini-batch Adam settings (lr 3e-4 in the dissertation's HULC/Decaf; we default higher
    for this small network trained from scratch in few epochs)."""
    epochs: int = 30
    batch_size: int = 256
    lr: float = 2e-3
    lr_decay: float = 0.93          # per epoch
    l2: float = 1e-5
    hidden: int = 32
    seed: int = 0
    output_weight: tuple = (1.0, 1.0, 1.0, 1.0, 1.0)
    history: list = field(default_factory=list)


def train(x: np.ndarray, y: np.ndarray, cfg: TrainConfig,
          on_epoch: Optional[Callable[[int, float, ContactCNN], None]] = None) -> ContactCNN:
    """Train on features ``x`` (N, C, W) and 0/1 labels ``y`` (N, 5); deterministic for a seed.

    The input normalisation (mean, 1/std per channel) is fitted on ``x`` first.
    """
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    if x.ndim != 3 or y.shape != (len(x), len(OUTPUT_NAMES)):
        raise InputShapeError(f"train: expected x (N, C, W) and y (N, {len(OUTPUT_NAMES)}), got {x.shape}, {y.shape}")
    model = ContactCNN.init(x.shape[1], cfg.hidden, x.shape[2], seed=cfg.seed)
    model.mean = x.mean(axis=(0, 2))
    model.inv_std = 1.0 / np.maximum(x.std(axis=(0, 2)), 1e-6)
    rng = np.random.default_rng(cfg.seed + 1)
    m = {p: np.zeros_like(getattr(model, p)) for p in ContactCNN.PARAMS}
    v = {p: np.zeros_like(getattr(model, p)) for p in ContactCNN.PARAMS}
    b1, b2, step = 0.9, 0.999, 0
    weight = np.asarray(cfg.output_weight, float)
    for epoch in range(cfg.epochs):
        lr = cfg.lr * cfg.lr_decay ** epoch
        order = rng.permutation(len(x))
        total = 0.0
        for s in range(0, len(x), cfg.batch_size):
            idx = order[s:s + cfg.batch_size]
            loss, g = model.loss_and_grads(x[idx], y[idx], weight, cfg.l2)
            total += loss * len(idx)
            step += 1
            for p in ContactCNN.PARAMS:
                m[p] = b1 * m[p] + (1 - b1) * g[p]
                v[p] = b2 * v[p] + (1 - b2) * g[p] ** 2
                mh = m[p] / (1 - b1 ** step)
                vh = v[p] / (1 - b2 ** step)
                setattr(model, p, getattr(model, p) - lr * mh / (np.sqrt(vh) + 1e-8))
        cfg.history.append(total / len(x))
        if on_epoch is not None:
            on_epoch(epoch, total / len(x), model)
    return model
