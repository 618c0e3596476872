"""A small TFLite -> ONNX converter for the op subset of the MediaPipe BlazePose models.

Why our own: the unmaintained ``tflite2onnx`` 0.4.1 mis-handles a padding tensor shared by
several PAD ops and has no DENSIFY (DESIGN.md §5); the full ``tf2onnx`` route needs
TensorFlow. The BlazePose detector and landmark models use only: CONV_2D,
DEPTHWISE_CONV_2D, ADD, PAD, MAX_POOL_2D, RESIZE_BILINEAR, RESHAPE, LOGISTIC,
CONCATENATION, DEPTH_TO_SPACE, plus constant-only DEQUANTIZE (float16 weights) and DENSIFY
(sparse weights), which are folded into float32 initialisers at conversion time.

Layout: TFLite is NHWC, ONNX convolutions are NCHW. The ONNX graph keeps the model's NHWC
input and output signatures (same names, same shapes) and runs NCHW inside; every tensor
carries a layout tag, and a Transpose is inserted where an op needs the NHWC view
(RESHAPE, graph outputs). Operator semantics follow the TFLite schema
(``schema.fbs``: padding SAME/VALID, fused activations, ``half_pixel_centers``) and the
ONNX operator specs (opset 17). The result is verified numerically against LiteRT by
``mocap_nodes.tools.fetch_models``; this module itself only needs ``tflite`` and ``onnx``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..errors import MocapError


class ConversionError(MocapError, RuntimeError):
    """The TFLite model uses something this converter does not support."""


_TFL_DTYPES = {0: np.float32, 1: np.float16, 2: np.int32, 3: np.uint8, 4: np.int64, 9: np.int8}
NCHW, PLAIN = "nchw", "plain"
_NHWC_TO_NCHW = (0, 3, 1, 2)
_NCHW_TO_NHWC = (0, 2, 3, 1)


@dataclass
class _Val:
    name: str                      # ONNX value name (dynamic) or None for constants
    const: Optional[np.ndarray]    # folded constant value (NHWC/TFLite layout) or None
    layout: str = PLAIN
    shape: tuple = ()              # TFLite (NHWC) static shape


def _opt(op, cls):
    import tflite
    tab = op.BuiltinOptions()
    o = getattr(tflite, cls)()
    o.Init(tab.Bytes, tab.Pos)
    return o


def _sparse_index_vector(dm, which: str) -> np.ndarray:
    import tflite
    typ = getattr(dm, f"Array{which}Type")()
    tab = getattr(dm, f"Array{which}")()
    cls = {1: tflite.Int32Vector, 2: tflite.Uint16Vector, 3: tflite.Uint8Vector}.get(typ)
    if cls is None:
        raise ConversionError(f"sparse index vector type {typ} not supported")
    v = cls()
    v.Init(tab.Bytes, tab.Pos)
    return v.ValuesAsNumpy().astype(np.int64)


def densify(values: np.ndarray, shape, sparsity) -> np.ndarray:
    """Expand a TFLite sparse tensor (identity traversal order, no block map, dense outer
    dimensions and one CSR-compressed last dimension) to a dense array."""
    order = list(sparsity.TraversalOrderAsNumpy()) if sparsity.TraversalOrderLength() else []
    if order != list(range(len(shape))) or sparsity.BlockMapLength():
        raise ConversionError(f"sparse layout with traversal order {order} / block map not supported")
    nd = sparsity.DimMetadataLength()
    fmts = [sparsity.DimMetadata(i).Format() for i in range(nd)]
    if nd != len(shape) or any(f != 0 for f in fmts[:-1]) or fmts[-1] != 1:
        raise ConversionError(f"sparse dim formats {fmts} not supported (expected dense..., CSR)")
    dm = sparsity.DimMetadata(nd - 1)
    seg = _sparse_index_vector(dm, "Segments")
    idx = _sparse_index_vector(dm, "Indices")
    rows = int(np.prod(shape[:-1]))
    if seg.size != rows + 1 or seg[-1] != values.size or idx.size != values.size:
        raise ConversionError("sparse tensor segments/indices inconsistent with its values")
    out = np.zeros((rows, shape[-1]), dtype=values.dtype)
    row_of = np.repeat(np.arange(rows), np.diff(seg))
    out[row_of, idx] = values
    return out.reshape(shape)


def _same_pads(in_hw, k_hw, s_hw, d_hw=(1, 1)):
    pads_b, pads_e = [], []
    for n, k, s, d in zip(in_hw, k_hw, s_hw, d_hw):
        out = math.ceil(n / s)
        total = max((out - 1) * s + (k - 1) * d + 1 - n, 0)
        pads_b.append(total // 2)
        pads_e.append(total - total // 2)
    return pads_b + pads_e


class _Builder:
    def __init__(self, model):
        import onnx.helper  # noqa: F401  (fail early if missing)
        self.m = model
        self.sg = model.Subgraphs(0)
        self.nodes, self.inits = [], []
        self.vals: dict[int, _Val] = {}
        self._n = 0

    # -- helpers -------------------------------------------------------------------------
    def uniq(self, base: str) -> str:
        self._n += 1
        return f"{base}__{self._n}"

    def node(self, op, inputs, outputs=None, **attrs):
        from onnx import helper
        outputs = outputs or [self.uniq(op)]
        self.nodes.append(helper.make_node(op, inputs, outputs, **attrs))
        return outputs[0]

    def init(self, arr: np.ndarray, base="c") -> str:
        from onnx import numpy_helper
        name = self.uniq(base)
        self.inits.append(numpy_helper.from_array(np.ascontiguousarray(arr), name))
        return name

    def tensor_const(self, ti: int) -> Optional[np.ndarray]:
        t = self.sg.Tensors(ti)
        buf = self.m.Buffers(t.Buffer())
        if buf is None or buf.DataLength() == 0:
            return None
        dt = _TFL_DTYPES.get(t.Type())
        if dt is None:
            raise ConversionError(f"tensor {t.Name()} has unsupported type {t.Type()}")
        raw = np.frombuffer(buf.DataAsNumpy().tobytes(), dtype=dt)
        shape = tuple(int(s) for s in t.ShapeAsNumpy()) if t.ShapeLength() else ()
        if t.Sparsity() is not None:
            return densify(raw, shape, t.Sparsity())
        return raw.reshape(shape)

    def val(self, ti: int) -> _Val:
        if ti not in self.vals:
            c = self.tensor_const(ti)
            if c is None:
                raise ConversionError(f"tensor {self.sg.Tensors(ti).Name()} used before it is produced")
            self.vals[ti] = _Val(None, c, PLAIN, c.shape)
        return self.vals[ti]

    def shape(self, ti: int) -> tuple:
        return tuple(int(s) for s in self.sg.Tensors(ti).ShapeAsNumpy())

    def dyn(self, v: _Val, want: str) -> str:
        """ONNX value name of ``v`` in layout ``want`` (constants become initialisers)."""
        if v.const is not None:
            arr = v.const.astype(np.float32) if v.const.dtype == np.float16 else v.const
            if want == NCHW and arr.ndim == 4:
                arr = arr.transpose(_NHWC_TO_NCHW)
            elif want == NCHW and arr.ndim == 1:
                arr = arr.reshape(-1, 1, 1)
            return self.init(arr)
        if v.layout == want or len(v.shape) != 4:
            return v.name
        perm = _NHWC_TO_NCHW if want == NCHW else _NCHW_TO_NHWC
        return self.node("Transpose", [v.name], perm=list(perm))

    def act(self, name: str, code: int) -> str:
        if code == 0:
            return name
        if code == 1:
            return self.node("Relu", [name])
        if code == 3:
            return self.node("Clip", [name, self.init(np.float32(0.0)), self.init(np.float32(6.0))])
        if code == 2:
            return self.node("Clip", [name, self.init(np.float32(-1.0)), self.init(np.float32(1.0))])
        if code == 4:
            return self.node("Tanh", [name])
        raise ConversionError(f"fused activation {code} not supported")

    def set_out(self, ti: int, name: str, layout: str):
        self.vals[ti] = _Val(name, None, layout, self.shape(ti))

    # -- ops -----------------------------------------------------------------------------
    def convert(self):
        from tflite.BuiltinOperator import BuiltinOperator as B
        names = {v: k for k, v in B.__dict__.items() if not k.startswith("_")}
        sg = self.sg
        from onnx import TensorProto, helper
        graph_inputs, graph_outputs = [], []
        for i in range(sg.InputsLength()):
            ti = sg.Inputs(i)
            nm = sg.Tensors(ti).Name().decode()
            shp = self.shape(ti)
            graph_inputs.append(helper.make_tensor_value_info(nm, TensorProto.FLOAT, list(shp)))
            v = _Val(nm, None, PLAIN, shp)
            if len(shp) == 4:
                v = _Val(self.node("Transpose", [nm], perm=list(_NHWC_TO_NCHW)), None, NCHW, shp)
            self.vals[ti] = v

        for oi in range(sg.OperatorsLength()):
            op = sg.Operators(oi)
            oc = self.m.OperatorCodes(op.OpcodeIndex())
            code = max(oc.BuiltinCode(), oc.DeprecatedBuiltinCode())
            opname = names.get(code, str(code))
            ins = [int(i) for i in op.InputsAsNumpy()]
            out = int(op.OutputsAsNumpy()[0])
            if opname == "DEQUANTIZE":
                src = self.val(ins[0])
                if src.const is None:
                    raise ConversionError("DEQUANTIZE of a non-constant tensor not supported")
                if src.const.dtype != np.float16:
                    raise ConversionError("only float16 DEQUANTIZE is supported")
                c = src.const.astype(np.float32)
                self.vals[out] = _Val(None, c, PLAIN, c.shape)
            elif opname == "DENSIFY":
                src = self.val(ins[0])
                if src.const is None:
                    raise ConversionError("DENSIFY of a non-constant tensor not supported")
                self.vals[out] = _Val(None, src.const, PLAIN, src.const.shape)
            elif opname in ("CONV_2D", "DEPTHWISE_CONV_2D"):
                dw = opname == "DEPTHWISE_CONV_2D"
                o = _opt(op, "DepthwiseConv2DOptions" if dw else "Conv2DOptions")
                x = self.val(ins[0])
                w = self.val(ins[1]).const
                if w is None:
                    raise ConversionError(f"{opname} with non-constant weights not supported")
                w = w.astype(np.float32)
                kh, kw = w.shape[1], w.shape[2]
                in_hw = x.shape[1:3]
                s = (o.StrideH(), o.StrideW())
                d = (o.DilationHFactor() or 1, o.DilationWFactor() or 1)
                pads = _same_pads(in_hw, (kh, kw), s, d) if o.Padding() == 0 else [0, 0, 0, 0]
                if dw:
                    cin = x.shape[3]
                    wo = w.reshape(kh, kw, -1).transpose(2, 0, 1)[:, None, :, :]
                    group = cin
                else:
                    wo = w.transpose(0, 3, 1, 2)
                    group = 1
                inputs = [self.dyn(x, NCHW), self.init(wo, "w")]
                if len(ins) > 2 and ins[2] >= 0:
                    b = self.val(ins[2]).const
                    inputs.append(self.init(b.astype(np.float32), "b"))
                y = self.node("Conv", inputs, kernel_shape=[kh, kw], strides=list(s),
                              dilations=list(d), pads=pads, group=group)
                self.set_out(out, self.act(y, o.FusedActivationFunction()), NCHW)
            elif opname == "ADD":
                o = _opt(op, "AddOptions")
                a, b = self.val(ins[0]), self.val(ins[1])
                lay = NCHW if (a.layout == NCHW or b.layout == NCHW) else PLAIN
                y = self.node("Add", [self.dyn(a, lay), self.dyn(b, lay)])
                self.set_out(out, self.act(y, o.FusedActivationFunction()), lay)
            elif opname == "PAD":
                x = self.val(ins[0])
                p = self.val(ins[1]).const
                if p is None or p.shape != (4, 2):
                    raise ConversionError("PAD needs constant 4x2 paddings")
                p = p.astype(np.int64)[list(_NHWC_TO_NCHW)]
                pads = np.concatenate([p[:, 0], p[:, 1]])
                y = self.node("Pad", [self.dyn(x, NCHW), self.init(pads, "pads")], mode="constant")
                self.set_out(out, y, NCHW)
            elif opname == "MAX_POOL_2D":
                o = _opt(op, "Pool2DOptions")
                x = self.val(ins[0])
                k = (o.FilterHeight(), o.FilterWidth())
                s = (o.StrideH(), o.StrideW())
                pads = _same_pads(x.shape[1:3], k, s) if o.Padding() == 0 else [0, 0, 0, 0]
                y = self.node("MaxPool", [self.dyn(x, NCHW)], kernel_shape=list(k),
                              strides=list(s), pads=pads)
                self.set_out(out, self.act(y, o.FusedActivationFunction()), NCHW)
            elif opname == "RESIZE_BILINEAR":
                o = _opt(op, "ResizeBilinearOptions")
                x = self.val(ins[0])
                oh, ow = self.shape(out)[1:3]
                mode = ("align_corners" if o.AlignCorners() else
                        "half_pixel" if o.HalfPixelCenters() else "asymmetric")
                sizes = np.array([x.shape[0], x.shape[3], oh, ow], np.int64)
                y = self.node("Resize", [self.dyn(x, NCHW), "", "", self.init(sizes, "sizes")],
                              mode="linear", coordinate_transformation_mode=mode)
                self.set_out(out, y, NCHW)
            elif opname == "RESHAPE":
                x = self.val(ins[0])
                oshape = self.shape(out)
                y = self.node("Reshape", [self.dyn(x, PLAIN), self.init(np.array(oshape, np.int64), "shape")])
                if len(oshape) == 4:
                    y = self.node("Transpose", [y], perm=list(_NHWC_TO_NCHW))
                    self.set_out(out, y, NCHW)
                else:
                    self.set_out(out, y, PLAIN)
            elif opname == "LOGISTIC":
                x = self.val(ins[0])
                self.set_out(out, self.node("Sigmoid", [self.dyn(x, x.layout)]), x.layout)
            elif opname == "CONCATENATION":
                o = _opt(op, "ConcatenationOptions")
                xs = [self.val(i) for i in ins]
                rank = len(xs[0].shape)
                axis = o.Axis() % rank
                lay = NCHW if (rank == 4 and any(v.layout == NCHW for v in xs)) else PLAIN
                if lay == NCHW:       # NHWC axis a sits at NCHW position perm.index(a)
                    axis = _NHWC_TO_NCHW.index(axis)
                y = self.node("Concat", [self.dyn(v, lay) for v in xs], axis=axis)
                self.set_out(out, self.act(y, o.FusedActivationFunction()), lay)
            elif opname == "DEPTH_TO_SPACE":
                o = _opt(op, "DepthToSpaceOptions")
                x = self.val(ins[0])
                y = self.node("DepthToSpace", [self.dyn(x, NCHW)], blocksize=o.BlockSize(), mode="DCR")
                self.set_out(out, y, NCHW)
            else:
                raise ConversionError(f"TFLite op {opname} is not supported by this converter")

        for i in range(sg.OutputsLength()):
            ti = sg.Outputs(i)
            nm = sg.Tensors(ti).Name().decode()
            v = self.vals[ti]
            src = self.dyn(v, PLAIN)
            self.node("Identity", [src], [nm])
            graph_outputs.append(helper.make_tensor_value_info(nm, TensorProto.FLOAT, list(self.shape(ti))))
        g = helper.make_graph(self.nodes, "converted", graph_inputs, graph_outputs, self.inits)
        model = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)],
                                  producer_name="mocap_nodes.tflite_onnx")
        model.ir_version = 8
        return model


def convert_tflite_bytes(data: bytes):
    """Convert a TFLite flatbuffer (bytes) into an ``onnx.ModelProto``."""
    import onnx
    import tflite
    model = tflite.Model.GetRootAsModel(data, 0)
    if model.SubgraphsLength() != 1:
        raise ConversionError(f"expected 1 subgraph, got {model.SubgraphsLength()}")
    proto = _Builder(model).convert()
    onnx.checker.check_model(proto)
    return proto
