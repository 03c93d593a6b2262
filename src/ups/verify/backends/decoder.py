"""A small decoder for Llama-architecture checkpoints (SmolLM2 and its kin), for one CPU core.

Why it exists: ``transformers`` pays for generality at every step (cache objects, mask
construction, hooks, the output head over every prompt position), and its bfloat16 path feeds
single-token steps to a matrix-matrix kernel that is slower than a matrix-vector product. This
module runs the same maths as ``LlamaForCausalLM`` with plain tensor ops: the key/value cache
and the rotary tables are allocated once per request, a step does one matrix-vector product per
projection, and only the positions whose next token is asked for go through the output head
(the last one, or each appended one when a drafted continuation is checked).

What bounds a decode step is then reading every weight once per generated token (540 MB in
float32, 330 MB in bfloat16 with the float32 head), at the 7-12 GB/s one core of these machines
gets: everything else is 4-7 ms of a 40-60 ms step. bfloat16 weights cut that traffic and let
prefill use the AMX matrix units (3-4x faster than float32).

Implemented (and checked in the config): RMSNorm, rotary position embeddings of the default
kind, grouped-query attention, a SwiGLU MLP without biases, tied or separate input and output
embeddings.

Precision: the projection weights and the attention run in the decoder's dtype (float32 or
bfloat16), while the residual stream, the norms and the output head stay in float32. Measured
on SmolLM2 against the float32 model, a bfloat16 residual stream doubles the error of the
next-token log-probabilities (to ~0.14), and a bfloat16 output head adds up to ~0.05 (it rounds
logits of magnitude 10-30 by up to 0.06) and reorders near-ties among the top five. With both
in float32 the error (~0.05-0.09) is close to what rounding the weights alone causes; the
float32 head costs ~5-7 ms per generated token, the residual stream a fraction of a millisecond.

A decoder holds one sequence at a time and is not thread-safe: callers serialise requests.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

DTYPES: dict[str, torch.dtype] = {"float32": torch.float32, "bfloat16": torch.bfloat16}
"""The weight types a decoder runs in, by the names ``LocalModel.load`` accepts."""

_CAPACITY_STEP = 256
"""Cache capacities are rounded up to a multiple of this, so that requests of similar lengths
reuse one allocation instead of reallocating for a few more positions."""


@dataclass(frozen=True)
class LlamaShape:
    """The dimensions and constants of a Llama checkpoint that the forward pass depends on."""

    vocab_size: int
    hidden_size: int
    layers: int
    heads: int
    kv_heads: int
    head_dim: int
    rms_eps: float
    rope_theta: float
    max_positions: int
    tied_embeddings: bool

    @classmethod
    def from_config(cls, config: Any) -> LlamaShape:
        """Read a ``transformers`` Llama config, refusing variants this decoder would get wrong."""
        problems = _unsupported(config)
        if problems:
            raise ValueError(
                "the decoder implements plain Llama checkpoints only; this one has "
                + "; ".join(problems)
            )
        heads = int(config.num_attention_heads)
        return cls(
            vocab_size=int(config.vocab_size),
            hidden_size=int(config.hidden_size),
            layers=int(config.num_hidden_layers),
            heads=heads,
            kv_heads=int(getattr(config, "num_key_value_heads", None) or heads),
            head_dim=int(getattr(config, "head_dim", None) or config.hidden_size // heads),
            rms_eps=float(config.rms_norm_eps),
            rope_theta=_rope_theta(config),
            max_positions=int(config.max_position_embeddings),
            tied_embeddings=bool(getattr(config, "tie_word_embeddings", False)),
        )


def _rope_parameters(config: Any) -> Mapping[str, Any]:
    """Rotary settings: ``rope_parameters`` since transformers 5, ``rope_scaling`` before."""
    for attribute in ("rope_parameters", "rope_scaling"):
        value = getattr(config, attribute, None)
        if value:
            return dict(value)
    return {}


def _rope_theta(config: Any) -> float:
    theta = _rope_parameters(config).get("rope_theta", getattr(config, "rope_theta", None))
    if theta is None:
        raise ValueError("the model config gives no rope_theta")
    return float(theta)


def _unsupported(config: Any) -> list[str]:
    """Every feature of ``config`` that the forward pass below does not implement."""
    problems = []
    model_type = getattr(config, "model_type", None)
    if model_type != "llama":
        problems.append(f"model_type {model_type!r}")
    if getattr(config, "hidden_act", "silu") != "silu":
        problems.append(f"activation {config.hidden_act!r}")
    problems.extend(
        f"{bias}=True" for bias in ("attention_bias", "mlp_bias") if getattr(config, bias, False)
    )
    rope = _rope_parameters(config)
    rope_type = rope.get("rope_type", rope.get("type", "default"))
    if rope_type != "default":
        problems.append(f"rotary embedding of type {rope_type!r}")
    return problems


@dataclass(frozen=True)
class _Layer:
    """One transformer block's weights; projections are ``[out, in]`` as in ``nn.Linear``."""

    attention_norm: torch.Tensor
    q: torch.Tensor
    k: torch.Tensor
    v: torch.Tensor
    o: torch.Tensor
    mlp_norm: torch.Tensor
    gate: torch.Tensor
    up: torch.Tensor
    down: torch.Tensor


_LAYER_MODULES = {
    "attention_norm": "input_layernorm",
    "q": "self_attn.q_proj",
    "k": "self_attn.k_proj",
    "v": "self_attn.v_proj",
    "o": "self_attn.o_proj",
    "mlp_norm": "post_attention_layernorm",
    "gate": "mlp.gate_proj",
    "up": "mlp.up_proj",
    "down": "mlp.down_proj",
}
"""Field of :class:`_Layer` -> module inside ``model.layers.<i>`` of a ``LlamaForCausalLM``."""


class _Context:
    """The key/value cache and the rotary tables for ``capacity`` positions, allocated once.

    Keys and values are laid out ``[layer, kv_head, position, head_dim]``, so that the keys one
    query attends to are a contiguous block per head. The sine table carries the sign of
    ``rotate_half``, so rotating ``x`` is ``x * cos + roll(x, head_dim / 2) * sin``.
    """

    def __init__(self, shape: LlamaShape, capacity: int, dtype: torch.dtype) -> None:
        size = (shape.layers, shape.kv_heads, capacity, shape.head_dim)
        self.capacity = capacity
        self.keys = torch.zeros(size, dtype=dtype)
        self.values = torch.zeros(size, dtype=dtype)
        # the same float32 arithmetic as transformers' default rotary embedding
        exponents = torch.arange(0, shape.head_dim, 2, dtype=torch.float32) / shape.head_dim
        inverse_frequencies = 1.0 / (shape.rope_theta**exponents)
        positions = torch.arange(capacity, dtype=torch.float32)[:, None]
        angles = (positions * inverse_frequencies).repeat(1, 2)
        sin = angles.sin()
        sin[:, : shape.head_dim // 2] *= -1
        # [position, 1, head_dim]: one row broadcasts over the heads of its position
        self.cos = angles.cos().to(dtype)[:, None]
        self.sin = sin.to(dtype)[:, None]


class LlamaDecoder:
    """Prefill a prompt, then extend it one token at a time; each call returns the float32
    logits (``[vocab]``) of the next token."""

    def __init__(
        self,
        shape: LlamaShape,
        embeddings: torch.Tensor,
        layers: Sequence[_Layer],
        final_norm: torch.Tensor,
        head: torch.Tensor,
    ) -> None:
        self.shape = shape
        self.dtype = layers[0].q.dtype
        self._embeddings = embeddings
        self._layers = tuple(layers)
        self._final_norm = final_norm
        self._head = head
        self._context: _Context | None = None
        self.length = 0
        """Positions in the cache: the prompt plus the tokens stepped since."""
        self._tokens: list[int] = []
        """The token at each of those positions."""

    @classmethod
    def from_state_dict(
        cls, config: Any, state: Mapping[str, torch.Tensor], dtype: torch.dtype
    ) -> LlamaDecoder:
        """Take the weights of a ``LlamaForCausalLM`` state dict, projections in ``dtype``.

        A float32 decoder uses the tensors in place: built from a float32 model, it shares
        that model's memory. A bfloat16 decoder copies every tensor, its float32 ones too, so
        that nothing keeps the source alive: tensors loaded from a safetensors file are views
        of one memory-mapped buffer, and keeping any of them would keep the whole file resident.
        """
        if dtype not in DTYPES.values():
            raise ValueError(f"unsupported dtype {dtype}: use one of {', '.join(DTYPES)}")
        shape = LlamaShape.from_config(config)

        def tensor(name: str, as_type: torch.dtype) -> torch.Tensor:
            if name not in state:
                raise ValueError(f"the checkpoint has no tensor {name!r}")
            source = state[name].detach()
            return source.to(as_type, copy=dtype != torch.float32).contiguous()

        def layer(index: int) -> _Layer:
            return _Layer(
                **{
                    field: tensor(
                        f"model.layers.{index}.{module}.weight",
                        torch.float32 if field.endswith("norm") else dtype,
                    )
                    for field, module in _LAYER_MODULES.items()
                }
            )

        embeddings = tensor("model.embed_tokens.weight", torch.float32)
        head = embeddings if shape.tied_embeddings else tensor("lm_head.weight", torch.float32)
        layers = [layer(index) for index in range(shape.layers)]
        return cls(shape, embeddings, layers, tensor("model.norm.weight", torch.float32), head)

    @torch.inference_mode()
    def prefill(self, ids: Sequence[int], *, reserve: int) -> torch.Tensor:
        """Start a new sequence with ``ids``, all positions in one pass, and return the logits
        of the token after them. ``reserve`` is the length the sequence may reach (prompt plus
        tokens to be stepped), so that the cache is allocated once per request at most."""
        if not ids:
            raise ValueError("prefill needs at least one token")
        self._ensure_capacity(max(reserve, len(ids)))
        self.length = 0
        self._tokens = [int(token) for token in ids]
        return self._forward(self._embeddings[torch.tensor(list(ids))])

    @torch.inference_mode()
    def step(self, token: int) -> torch.Tensor:
        """Append one token to the sequence and return the logits of the next one."""
        if self._context is None or self.length == 0:
            raise RuntimeError("step() continues a sequence: call prefill() first")
        if self.length >= self._context.capacity:
            raise ValueError(
                f"the sequence already fills the {self._context.capacity} positions reserved "
                "by prefill(); reserve more"
            )
        self._tokens.append(int(token))
        return self._forward(self._embeddings[token])

    @torch.inference_mode()
    def extend(self, ids: Sequence[int]) -> torch.Tensor:
        """Append several tokens in one pass and return the logits after each of them
        (``[len(ids), vocab]``): what as many :meth:`step` calls would return, up to float
        rounding, for about the cost of two steps when a handful of tokens is appended (every
        weight is read once). A drafted continuation is checked this way."""
        if not ids:
            raise ValueError("extend needs at least one token")
        if self._context is None or self.length == 0:
            raise RuntimeError("extend() continues a sequence: call prefill() first")
        if self.length + len(ids) > self._context.capacity:
            raise ValueError(
                f"{len(ids)} more tokens overflow the {self._context.capacity} positions "
                "reserved by prefill(); reserve more"
            )
        self._tokens.extend(int(token) for token in ids)
        return self._forward(self._embeddings[torch.tensor(list(ids))], every_position=True)

    @property
    def tokens(self) -> tuple[int, ...]:
        """The sequence the cache holds: the prompt and every token stepped since."""
        return tuple(self._tokens)

    def rewind(self, length: int) -> None:
        """Go back to the sequence's first ``length`` positions, which stay cached, so that a
        different continuation can be stepped from there (a reply branch that leaves the greedy
        reply). Nothing is recomputed, and what follows is computed as it was the first time:
        a request's results do not depend on how often it rewinds."""
        if not 0 < length <= self.length:
            raise ValueError(f"can rewind to 1..{self.length} positions, not {length}")
        self.length = length
        del self._tokens[length:]

    @torch.inference_mode()
    def hidden_states(self, ids: Sequence[int], blocks: int) -> torch.Tensor:
        """The residual stream (float32, ``[tokens, hidden]``) after the first ``blocks``
        blocks, for reading features of a prompt (``transformers``' ``hidden_states[blocks]``).
        It ends the cached sequence and leaves none: the blocks after ``blocks`` hold nothing
        for these positions, so no step may follow (call :meth:`prefill` first)."""
        if not ids:
            raise ValueError("hidden_states needs at least one token")
        if not 0 <= blocks <= len(self._layers):
            raise ValueError(f"blocks must be in 0..{len(self._layers)}, got {blocks}")
        self._ensure_capacity(len(ids))
        self.length = 0
        self._tokens = []
        hidden = self._embeddings[torch.tensor(list(ids))]
        for index, layer in enumerate(self._layers[:blocks]):
            hidden = self._block(index, layer, hidden, 0, len(ids))
        return hidden

    def _ensure_capacity(self, positions: int) -> None:
        if positions > self.shape.max_positions:
            raise ValueError(
                f"{positions} positions exceed the model's context of {self.shape.max_positions}"
            )
        if self._context is None or self._context.capacity < positions:
            rounded = -(-positions // _CAPACITY_STEP) * _CAPACITY_STEP
            self._context = None  # free the old cache before allocating a larger one
            self._context = _Context(self.shape, min(rounded, self.shape.max_positions), self.dtype)

    def _forward(self, hidden: torch.Tensor, *, every_position: bool = False) -> torch.Tensor:
        """Run ``hidden`` (float32, ``[tokens, hidden]`` for several positions, ``[hidden]``
        for a step) through every block at the next positions; return the last position's
        logits, or with ``every_position`` each position's (``[tokens, vocab]``)."""
        start = self.length
        end = start + (len(hidden) if hidden.dim() == 2 else 1)
        for index, layer in enumerate(self._layers):
            hidden = self._block(index, layer, hidden, start, end)
        self.length = end
        if every_position:
            return nn.functional.linear(self._norm(hidden, self._final_norm), self._head)
        last = hidden[-1] if hidden.dim() == 2 else hidden
        return torch.mv(self._head, self._norm(last, self._final_norm))

    def _norm(self, hidden: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
        return nn.functional.rms_norm(hidden, hidden.shape[-1:], weight, self.shape.rms_eps)

    def _block(
        self, index: int, layer: _Layer, hidden: torch.Tensor, start: int, end: int
    ) -> torch.Tensor:
        """One transformer block: attention, then the MLP, each with a pre-norm and residual."""
        normed = self._norm(hidden, layer.attention_norm).to(self.dtype)
        hidden = hidden + _linear(layer.o, self._attention(index, layer, normed, start, end))
        normed = self._norm(hidden, layer.mlp_norm).to(self.dtype)
        gated = nn.functional.silu(_linear(layer.gate, normed)) * _linear(layer.up, normed)
        return hidden + _linear(layer.down, gated)

    def _attention(
        self, index: int, layer: _Layer, normed: torch.Tensor, start: int, end: int
    ) -> torch.Tensor:
        """Causal grouped-query attention of positions ``start:end`` over ``0:end``.

        A prefill starts at position 0, so a causal mask over its own tokens is the whole
        mask; a one-token step attends to every cached position and needs none; several
        tokens appended to a cached sequence see all of it and the ones before them.
        """
        context = self._context
        assert context is not None
        shape = self.shape
        q = _linear(layer.q, normed).view(-1, shape.heads, shape.head_dim)
        k = _linear(layer.k, normed).view(-1, shape.kv_heads, shape.head_dim)
        v = _linear(layer.v, normed).view(-1, shape.kv_heads, shape.head_dim)
        cos, sin = context.cos[start:end], context.sin[start:end]
        keys, values = context.keys[index], context.values[index]
        keys[:, start:end] = _rotate(k, cos, sin).transpose(0, 1)
        values[:, start:end] = v.transpose(0, 1)
        mask = None
        if start > 0 and end - start > 1:
            positions = torch.arange(end)
            mask = positions[None, :] <= positions[start:end, None]
        out = nn.functional.scaled_dot_product_attention(
            _rotate(q, cos, sin).transpose(0, 1)[None],
            keys[None, :, :end],
            values[None, :, :end],
            attn_mask=mask,
            is_causal=start == 0 and end - start > 1,
            enable_gqa=True,
        )
        return out[0].transpose(0, 1).reshape(*normed.shape[:-1], -1)


def _linear(weight: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """``x @ weight.T``. One vector goes through ``mv``: for bfloat16 weights it is ~1.3x faster
    than the matrix-matrix kernel that ``nn.functional.linear`` picks for a single row."""
    return torch.mv(weight, x) if x.dim() == 1 else nn.functional.linear(x, weight)


def _rotate(x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """Rotary embedding of ``x`` (``[tokens, heads, head_dim]``): transformers'
    ``apply_rotary_pos_emb``, with the sign of ``rotate_half`` folded into ``sin``."""
    return torch.addcmul(x * cos, torch.roll(x, x.shape[-1] // 2, dims=-1), sin)
