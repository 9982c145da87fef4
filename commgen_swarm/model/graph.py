"""The velocity field's layers as one ONNX Runtime graph: the execution form of every decision.

The field (input layer, residual blocks, output head of
:class:`~commgen_swarm.model.flow.VelocityField`) is most of a decision's arithmetic. Run as
NumPy calls it is ~45 small operations, each paying NumPy's per-call overhead; run as one graph
(ONNX Runtime's fused kernels, one call from Python) it takes half the time at every batch size
(2 rows: 59 vs 113 us; 512 rows: 2.8 vs 5.6 ms, one thread; docs/BENCHMARKS.md). The graph is built
here from the weights :class:`~commgen_swarm.model.fast.FastNetwork` copies out of the torch
modules (nothing written beside them) in a few milliseconds, with the modules' own operations:
``Gemm`` for a linear layer, ``LayerNormalization``, and SiLU as ``x * Sigmoid(x)``.

A row's result does not depend on how many rows share the call (each row's products and
normalisation are computed alone), which the batched evaluator's equality tests rely on
(tests/test_fast_evaluation.py). A call runs on one thread; a call of
:data:`PARALLEL_ROWS` rows or more runs on :func:`~commgen_swarm.compute.inference_threads`
threads when that is more than one (a second session of the same graph whose threads sleep
between calls instead of spinning: spinning, they fought the caller's own NumPy work and made a
batched evaluation step 1.5x slower; sleeping, 2 threads made it 1.5x faster at N=4,
docs/BENCHMARKS.md). ONNX Runtime splits a product over rows and columns, never along the sum,
so a row's numbers are the same on any number of threads (tested).
"""

from __future__ import annotations

import struct

import numpy as np

# --- the ONNX model format, written directly -----------------------------------------------
# A model is a protobuf message (onnx.proto). The few message kinds these graphs need are
# encoded here, so that a process builds its graphs without importing the ``onnx`` package
# (0.7 s of start-up in every agent process); tests/test_graph.py checks the bytes with onnx's
# own checker where it is installed. Field numbers are onnx.proto's.

_FLOAT, _INT64, _BOOL = 1, 7, 9  # TensorProto.DataType
_NUMPY_TYPES = {np.dtype(np.float32): _FLOAT, np.dtype(np.int64): _INT64, np.dtype(np.bool_): _BOOL}
_ATTR_FLOAT, _ATTR_INT, _ATTR_INTS = 1, 2, 7  # AttributeProto.AttributeType
IR_VERSION, OPSET = 8, 17


def _varint(n: int) -> bytes:
    n &= (1 << 64) - 1  # negative int64s as their two's complement
    out = bytearray()
    while True:
        byte, n = n & 0x7F, n >> 7
        out.append(byte | (0x80 if n else 0))
        if not n:
            return bytes(out)


def _field_int(number: int, value: int) -> bytes:
    return _varint(number << 3) + _varint(int(value))


def _field_bytes(number: int, payload: bytes | str) -> bytes:
    payload = payload.encode() if isinstance(payload, str) else payload
    return _varint(number << 3 | 2) + _varint(len(payload)) + payload


def _field_float(number: int, value: float) -> bytes:
    return _varint(number << 3 | 5) + struct.pack("<f", value)


def _tensor(name: str, value: np.ndarray) -> bytes:
    """TensorProto: dims 1, data_type 2, name 8, raw_data 9 (little-endian)."""
    out = b"".join(_field_int(1, d) for d in value.shape) + _field_int(2, _NUMPY_TYPES[value.dtype])
    return out + _field_bytes(8, name) + _field_bytes(9, value.astype(value.dtype.newbyteorder("<")).tobytes())


def _attribute(name: str, value: int | float | list) -> bytes:
    """AttributeProto: name 1, f 2, i 3, ints 8, type 20."""
    if isinstance(value, list):
        return _field_bytes(1, name) + b"".join(_field_int(8, v) for v in value) + _field_int(20, _ATTR_INTS)
    if isinstance(value, float):
        return _field_bytes(1, name) + _field_float(2, value) + _field_int(20, _ATTR_FLOAT)
    return _field_bytes(1, name) + _field_int(3, value) + _field_int(20, _ATTR_INT)


def _node(op: str, inputs: list[str], output: str | list[str], attrs: dict) -> bytes:
    """NodeProto: input 1, output 2, name 3, op_type 4, attribute 5 (named after its first output)."""
    outputs = [output] if isinstance(output, str) else list(output)
    out = b"".join(_field_bytes(1, x) for x in inputs) + b"".join(_field_bytes(2, y) for y in outputs) \
        + _field_bytes(3, outputs[0])
    return out + _field_bytes(4, op) + b"".join(_field_bytes(5, _attribute(k, v)) for k, v in attrs.items())


def value_info(name: str, elem_type: int, shape: list) -> bytes:
    """ValueInfoProto (name 1, type 2) of a tensor: TypeProto.tensor_type 1 -> elem_type 1,
    shape 2 -> dim 1 -> dim_value 1 (an int) or dim_param 2 (a name: a dynamic axis)."""
    dims = b"".join(_field_bytes(1, _field_bytes(2, d) if isinstance(d, str) else _field_int(1, d)) for d in shape)
    tensor_type = _field_int(1, elem_type) + _field_bytes(2, dims)
    return _field_bytes(1, name) + _field_bytes(2, _field_bytes(1, tensor_type))


class _Graph:
    """A small ONNX graph under construction: constant weights, nodes, and the helpers for the
    modules' layers (a linear layer, SiLU, layer normalisation)."""

    def __init__(self) -> None:
        self.inits, self.nodes = [], []

    def const(self, name: str, value, dtype=np.float32) -> str:
        self.inits.append(_tensor(name, np.ascontiguousarray(value, dtype=dtype)))
        return name

    def node(self, op: str, inputs: list[str], name: str, **attrs) -> str:
        self.nodes.append(_node(op, inputs, name, attrs))
        return name

    def linear(self, x: str, w: np.ndarray, b: np.ndarray, name: str, matrix: bool = True) -> str:
        """x [..., in] @ w [in, out] + b [out]: ``Gemm`` on a matrix, ``MatMul`` + ``Add`` on more axes."""
        if matrix:  # (the weight stored [out, in], as torch's; MLAS's product ran faster so on this machine)
            return self.node("Gemm", [x, self.const(f"{name}.w", np.asarray(w).T), self.const(f"{name}.b", b)], name,
                             transB=1)
        return self.node("Add", [self.node("MatMul", [x, self.const(f"{name}.w", w)], f"{name}.mm"),
                                 self.const(f"{name}.b", b)], name)

    def split(self, x: str, sizes: list[int], names: list[str], axis: int) -> list[str]:
        """x cut along ``axis`` into parts of ``sizes`` -> their names."""
        self.nodes.append(_node("Split", [x, self.const(f"{names[0]}.sizes", sizes, np.int64)], names, {"axis": axis}))
        return names

    def silu(self, x: str, name: str) -> str:
        return self.node("Mul", [x, self.node("Sigmoid", [x], f"{name}.sig")], name)

    def norm(self, x: str, w: np.ndarray, b: np.ndarray, eps: float, name: str) -> str:
        return self.node("LayerNormalization", [x, self.const(f"{name}.w", w), self.const(f"{name}.b", b)], name,
                         axis=-1, epsilon=float(eps))

    def serialise(self, name: str, inputs: list[bytes], outputs: list[bytes]) -> bytes:
        """ModelProto (ir_version 1, opset_import 8 -> version 2, graph 7) around a GraphProto
        (node 1, name 2, initializer 5, input 11, output 12)."""
        graph = (b"".join(_field_bytes(1, n) for n in self.nodes) + _field_bytes(2, name)
                 + b"".join(_field_bytes(5, t) for t in self.inits)
                 + b"".join(_field_bytes(11, v) for v in inputs) + b"".join(_field_bytes(12, v) for v in outputs))
        return _field_int(1, IR_VERSION) + _field_bytes(8, _field_int(2, OPSET)) + _field_bytes(7, graph)


def _field_layers(g: _Graph, inp, blocks, out, eps: float, x: str = "x") -> str:
    """The field's nodes from its input x to its output (out None: to the last block's output)."""
    h = g.linear(x, *inp, "input")
    for k, (nw, nb, w1, b1, w2, b2) in enumerate(blocks):
        t = g.linear(g.silu(g.norm(h, nw, nb, eps, f"b{k}.norm"), f"b{k}.s1"), w1, b1, f"b{k}.fc1")
        t = g.linear(g.silu(t, f"b{k}.s2"), w2, b2, f"b{k}.fc2")
        h = g.node("Add", [h, t], f"b{k}.out")
    if out is None:
        return h
    nw, nb, w, b = out
    return g.linear(g.silu(g.norm(h, nw, nb, eps, "out.norm"), "out.s"), w, b, "out.fc")


def _field_model(inp, blocks, out, eps: float) -> bytes:
    """Serialised ONNX model ``x [R, IN] -> y [R, K * 2]`` of the field's layers: inp = (w [IN, W],
    b [W]); blocks = [(norm w, norm b, w1 [W, W], b1, w2 [W, W], b2)]; out = (norm w, norm b,
    w [W, K * 2], b)."""
    g = _Graph()
    g.node("Identity", [_field_layers(g, inp, blocks, out, eps)], "y")
    return g.serialise("velocity_field", [value_info("x", _FLOAT, ["rows", int(inp[0].shape[0])])],
                       [value_info("y", _FLOAT, ["rows", int(out[2].shape[1])])])


def _euler_model(inp, blocks, out, eps: float, guided: bool) -> bytes:
    """Serialised ONNX model of one Euler step of the (guided) field, the rows all alike::

        x [C * R, IN], a [R, K * 2], coef [1], mix [2] -> a + coef * u [R, K * 2]

    x the field's input rows (C = 1: u = y; ``guided``, C = 2: the R conditioned rows, then the
    R null rows, and u = mix[0] * y_null + mix[1] * y_cond with mix = (1 - w, w)), a the plans
    being integrated. The same float32 operations, in the same order, as the NumPy form of
    :func:`~commgen_swarm.model.fast.guided_step` on rows that differ."""
    g = _Graph()
    _euler_tail(g, _field_layers(g, inp, blocks, out, eps), guided)
    k2 = int(out[2].shape[1])
    inputs = [value_info("x", _FLOAT, ["rows", int(inp[0].shape[0])]), value_info("a", _FLOAT, ["plans", k2]),
              value_info("coef", _FLOAT, [1])] + ([value_info("mix", _FLOAT, [2])] if guided else [])
    return g.serialise("euler_step", inputs, [value_info("next", _FLOAT, ["plans", k2])])


def _euler_tail(g: _Graph, y: str, guided: bool) -> str:
    """The step after the field's output y: ``next = a + coef * u``, u = y, or (``guided``) the mix
    ``mix[0] * y_null + mix[1] * y_cond`` of y's first R rows (conditioned) and last R (null), R
    the rows of ``a``."""
    if guided:
        zero, one, two = (g.const(f"e.i{k}", [k], np.int64) for k in range(3))
        rows = g.node("Slice", [g.node("Shape", ["a"], "a.shape"), zero, one], "rows")
        big = g.const("end", [2 ** 62], np.int64)
        y_cond = g.node("Slice", [y, zero, rows, zero], "y.cond")
        y_null = g.node("Slice", [y, rows, big, zero], "y.null")
        w_null = g.node("Slice", ["mix", zero, one], "mix.null")
        w_cond = g.node("Slice", ["mix", one, two], "mix.cond")
        y = g.node("Add", [g.node("Mul", [w_null, y_null], "u.null"), g.node("Mul", [w_cond, y_cond], "u.cond")], "u")
    return g.node("Add", ["a", g.node("Mul", ["coef", y], "step")], "next")


def _aggregate_model(own_first, interaction, compatibility, split: int, pairs_first=None) -> bytes:
    """Serialised ONNX model of the aggregation after the pairs' first layer (the factored form of
    :meth:`~commgen_swarm.model.communication.CommunicationModule.aggregate`)::

        own [M, d], pre [M, N, 2h], received [M, N] bool -> m_bar [M, d_c]

    pre is the first layer of I and alpha (stacked) less the receiver's part, which is added here
    (own_first = (w [d, 2h], b [2h])); then SiLU, I's hidden layers on the first ``split`` columns,
    alpha's layers on the rest, the softmax over the received pairs, the weighted sum, and I's
    last layer. Every row must have received something (the caller handles the others).

    With ``pairs_first`` (w [P, 2h]: the senders' rows of that first layer) the graph reads the
    pairs' inputs instead, ``pairs [M, N, P]`` (each sender's learned message and the pair's
    geometry), and computes pre itself (the per-agent form: one call instead of a NumPy product
    and a call)."""
    g = _Graph()
    _aggregate_layers(g, own_first, interaction, compatibility, split, pairs_first)
    width = int(own_first[0].shape[1])
    w_last = interaction[-1][0]
    pairs_in = value_info("pre", _FLOAT, ["rows", "peers", width]) if pairs_first is None else \
        value_info("pairs", _FLOAT, ["rows", "peers", int(np.shape(pairs_first)[0])])
    return g.serialise(
        "aggregate",
        [value_info("own", _FLOAT, ["rows", int(own_first[0].shape[0])]),
         pairs_in, value_info("received", _BOOL, ["rows", "peers"])],
        [value_info("m_bar", _FLOAT, ["rows", int(w_last.shape[1])])])


def _aggregate_layers(g: _Graph, own_first, interaction, compatibility, split: int, pairs_first=None,
                      output: str = "m_bar") -> str:
    """The nodes of :func:`_aggregate_model` from its inputs (``own``, ``pre`` or ``pairs``,
    ``received``) to ``output``."""
    axis1 = g.const("axis1", [1], np.int64)
    axis2 = g.const("axis2", [2], np.int64)
    own = g.linear("own", *own_first, "own_part")
    pre_in = "pre" if pairs_first is None else g.node("MatMul", ["pairs", g.const("pairs.w", pairs_first)], "pre")
    pre = g.node("Add", [pre_in, g.node("Unsqueeze", [own, axis1], "own_part3")], "pre_all")
    hidden = g.silu(pre, "hidden")
    width = int(own_first[0].shape[1])
    starts = [g.const("z.start", [0], np.int64), g.const("c.start", [split], np.int64)]
    ends = [g.const("z.end", [split], np.int64), g.const("c.end", [width], np.int64)]
    z = g.node("Slice", [hidden, starts[0], ends[0], axis2], "z0")
    c = g.node("Slice", [hidden, starts[1], ends[1], axis2], "c0")
    for k, (w, b) in enumerate(interaction[1:-1]):
        z = g.silu(g.linear(z, w, b, f"i{k}", matrix=False), f"i{k}.s")
    layers = compatibility[1:]
    for k, (w, b) in enumerate(layers):
        c = g.linear(c, w, b, f"a{k}", matrix=False)
        if k < len(layers) - 1:
            c = g.silu(c, f"a{k}.s")
    alpha = g.node("Squeeze", [c, axis2], "alpha")
    scores = g.node("Where", ["received", alpha, g.const("minus_inf", -np.inf)], "scores")
    shifted = g.node("Sub", [scores, g.node("ReduceMax", [scores], "max", axes=[1], keepdims=1)], "shifted")
    e = g.node("Exp", [shifted], "e")
    weights = g.node("Div", [e, g.node("ReduceSum", [e, axis1], "sum", keepdims=1)], "weights")
    pooled = g.node("MatMul", [g.node("Unsqueeze", [weights, axis1], "weights3"), z], "pooled3")
    pooled = g.node("Squeeze", [pooled, axis1], "pooled")
    w_last, b_last = interaction[-1]
    return g.node("Identity", [g.linear(pooled, w_last, b_last, "i_last")], output)


def _decide_one_model(aggregation: tuple, field: tuple, null: np.ndarray, guided: bool = True) -> bytes:
    """Serialised ONNX model of one agent's guided Euler step from what it heard (the per-agent
    form's aggregation and step as one graph)::

        own [1, d], pairs [k, P], base [1, IN - d_c], a [1, K * 2], coef [1], mix [1, 2]
            -> a + coef * u [1, K * 2]

    aggregation = (own_first, interaction, compatibility, split, pairs_first) as
    :func:`_aggregate_model` (m_bar from the pairs, every one of the k heard); base the field's
    input row without its condition (the plan a, the features, tau's embedding); the field (inp,
    blocks, out, eps) runs on the null row ``[base, null]`` and the conditioned row
    ``[base, m_bar]``, and u = mix[0] * y_null + mix[1] * y_cond, mix = (1 - w, w).

    The aggregation's and the field's functions, in fewer nodes than :func:`_aggregate_model` then
    :func:`_euler_model` (the shipped network's: 49 -> 32 nodes after ONNX Runtime's fusions; a node
    costs ~0.6 us here whatever it computes): the pairs'
    first layer one ``Gemm`` with the receiver's part as its bias, the softmax one node (every
    pair heard: nothing to mask), the weighted sum one product, and the guidance mix taken on
    the output layer's input (the layer is affine and the mix's weights sum to 1, so mixing
    before it is mixing after it), which then runs on one row. Equal to the two graphs up to
    float32 rounding (``tests/test_graph.py``).

    ``guided=False`` (a network run at w = 1, such as a guidance-distilled one): the field runs on
    the conditioned row alone, without ``mix`` (``a + coef * y_cond``)."""
    g = _Graph()
    own_first, interaction, compatibility, split, pairs_first = aggregation
    own = g.linear("own", *own_first, "own_part")                                   # [1, 2h]
    pre = g.node("Gemm", ["pairs", g.const("pairs.w", np.asarray(pairs_first).T), own], "pre", transB=1)  # [k, 2h]
    hidden = g.silu(pre, "hidden")
    width = int(own_first[0].shape[1])
    z, c = g.split(hidden, [split, width - split], ["z0", "c0"], axis=1)          # I's part, alpha's part
    for k, (w, b) in enumerate(interaction[1:-1]):
        z = g.silu(g.linear(z, w, b, f"i{k}"), f"i{k}.s")
    layers = compatibility[1:]
    for k, (w, b) in enumerate(layers):
        c = g.linear(c, w, b, f"a{k}")
        if k < len(layers) - 1:
            c = g.silu(c, f"a{k}.s")
    weights = g.node("Softmax", [c], "weights", axis=0)                            # [k, 1]
    pooled = g.node("Gemm", [weights, z], "pooled", transA=1)                       # [1, h]
    m_bar = g.linear(pooled, *interaction[-1], "m_bar")                             # [1, d_c]
    cond = g.node("Concat", ["base", m_bar], "x.cond", axis=1)
    if guided:
        empty = g.node("Concat", ["base", g.const("d.null", np.asarray(null, np.float32)[None])], "x.null", axis=1)
        h = g.node("Concat", [empty, cond], "x.both", axis=0)                       # [2, IN]: null, cond
    else:
        h = cond                                                                    # [1, IN]
    inp, blocks, (nw, nb, w, b), eps = field
    h = _field_layers(g, inp, blocks, None, eps, x=h)
    h = g.silu(g.norm(h, nw, nb, eps, "out.norm"), "out.s")
    mixed = g.node("MatMul", ["mix", h], "mixed") if guided else h                 # [1, W]
    u = g.linear(mixed, w, b, "out.fc")
    g.node("Add", ["a", g.node("Mul", ["coef", u], "step")], "next")
    k2, width_in = int(w.shape[1]), int(inp[0].shape[0])
    return g.serialise("decide_one", [
        value_info("own", _FLOAT, [1, int(own_first[0].shape[0])]),
        value_info("pairs", _FLOAT, ["peers", int(np.shape(pairs_first)[0])]),
        value_info("base", _FLOAT, [1, width_in - int(np.shape(null)[0])]),
        value_info("a", _FLOAT, [1, k2]), value_info("coef", _FLOAT, [1])]
        + ([value_info("mix", _FLOAT, [1, 2])] if guided else []),
        [value_info("next", _FLOAT, [1, k2])])


def _mlp_model(layers, raw: int = 0) -> bytes:
    """Serialised ONNX model ``x [R, in] -> y [R, out]`` of an MLP (layers = [(w [in, h], b [h]), ...],
    SiLU between them), as :func:`~commgen_swarm.model.communication.mlp` builds it; with ``raw``
    > 0 a second input ``raw [R, raw]`` is appended to the output, ``y [R, out + raw]`` (a
    pair-geometry message: the learned part, then the sender's observation)."""
    g = _Graph()
    h = "x"
    for k, (w, b) in enumerate(layers):
        h = g.linear(h, w, b, f"l{k}")
        if k < len(layers) - 1:
            h = g.silu(h, f"l{k}.s")
    width = int(layers[-1][0].shape[1])
    inputs = [value_info("x", _FLOAT, ["rows", int(layers[0][0].shape[0])])]
    if raw:
        g.node("Concat", [h, "raw"], "y", axis=1)
        inputs.append(value_info("raw", _FLOAT, ["rows", int(raw)]))
    else:
        g.node("Identity", [h], "y")
    return g.serialise("mlp", inputs, [value_info("y", _FLOAT, ["rows", width + int(raw)])])


class Compiled:
    """One graph in an ONNX Runtime session, called with its inputs by name -> its one output.

    ``InferenceSession.run`` checks the feed's names and looks up the output names on every call
    (3-4 us of Python, a tenth of a per-agent decision's graph time); the graphs here are built
    with known names, so the call goes to the session's own ``run`` directly."""

    def __init__(self, model: bytes, output: str, threads: int | None = None) -> None:
        from commgen_swarm.compute import inference_threads

        self.threads = inference_threads() if threads is None else max(1, int(threads))
        self.session = _session(model)
        self.output = [output]
        self._run = _bound_run(self.session)
        # large calls on several threads: a second session, threads asleep between calls
        self._run_parallel = _bound_run(_session(model, self.threads)) if self.threads > 1 else self._run

    def __call__(self, **feeds: np.ndarray) -> np.ndarray:
        rows = next(iter(feeds.values())).shape[0]
        run = self._run_parallel if rows >= PARALLEL_ROWS else self._run
        return run(self.output, feeds, None)[0]


PARALLEL_ROWS = 64  # from here a call goes to the multi-threaded session (below it, waking the
# second thread cost more than it saved: a step of 8 agents 1.20 -> 1.33 ms with 2 threads)


def _bound_run(session):
    return getattr(session, "_sess", session).run  # the bound C++ method (ORT 1.x)


def mlp_session(layers, raw: int = 0) -> Compiled:
    """:func:`_mlp_model` compiled: ``graph(x=x [R, in])`` -> y [R, out] float32 (with ``raw``:
    ``graph(x=, raw=[R, raw])`` -> [R, out + raw])."""
    return Compiled(_mlp_model(layers, raw), "y")


def _session(model: bytes, threads: int = 1):
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    if threads > 1:  # the pool's threads sleep between calls rather than spin
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.log_severity_level = 3
    return ort.InferenceSession(model, options, providers=["CPUExecutionProvider"])


def aggregate_session(own_first, interaction, compatibility, split: int, pairs_first=None) -> Compiled:
    """:func:`_aggregate_model` compiled: ``graph(own=own, pre=pre, received=received)`` (with
    ``pairs_first``: ``pairs=pairs`` instead of ``pre``) -> m_bar [M, d_c] float32."""
    return Compiled(_aggregate_model(own_first, interaction, compatibility, split, pairs_first), "m_bar")


def decide_one_session(aggregation: tuple, field: tuple, null: np.ndarray, guided: bool = True) -> Compiled:
    """:func:`_decide_one_model` compiled: ``graph(own=, pairs=, base=, a=, coef=, mix=)`` (no
    ``mix`` unless ``guided``) -> the plan after one Euler step [1, K * 2] float32."""
    return Compiled(_decide_one_model(aggregation, field, null, guided), "next")


def euler_session(inp, blocks, out, eps: float = 1e-5, guided: bool = True) -> Compiled:
    """:func:`_euler_model` compiled: ``graph(x=x, a=a, coef=coef, mix=mix)`` (``mix`` only when
    ``guided``) -> the plans after one Euler step [R, K * 2] float32."""
    return Compiled(_euler_model(inp, blocks, out, eps, guided), "next")


def field_session(inp, blocks, out, eps: float = 1e-5) -> Compiled:
    """The field's layers compiled (arguments as :func:`_field_model`): ``graph(x=x [R, IN]
    float32)`` -> [R, K * 2] float32."""
    return Compiled(_field_model(inp, blocks, out, eps), "y")
