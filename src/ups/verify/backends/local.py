"""The embedded, fully offline backend: a small GGUF model run on CPU.

:class:`LocalModel` owns the weights and the decoding loop (greedy or seeded sampling, stop
sequences, per-token log-probabilities and top alternatives, which the OpenAI-compatible server
reports); :class:`LocalBackend` exposes it through the :class:`~ups.verify.backends.base.Backend`
protocol. ``transformers`` loads the weights and the tokenizer; the forward passes run in
:class:`~ups.verify.backends.decoder.LlamaDecoder`, without transformers' per-step overhead and
optionally with bfloat16 weights. Loaded models are shared within a process, so building
several score functions on ``local:smollm2`` loads the weights once.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy.typing as npt

from ups.runs import file_sha256
from ups.verify.backends.base import (
    ChoiceDistribution,
    Completion,
    GeneratedToken,
    Message,
    Prompt,
    ReplyBranches,
    check_branching,
    check_candidates,
    check_sampling,
    logsumexp,
    truncate_at_stop,
)
from ups.verify.backends.drafting import DraftSettings, draft_continuation
from ups.verify.backends.spec import BackendSpec
from ups.verify.backends.weights import converted_dir, merge_lora, resolve_source
from ups.verify.errors import NotSupportedError
from ups.verify.intent_head import (
    INTENT_HEAD_FILE,
    IntentFeatures,
    IntentReader,
    load_intent_reader,
)
from ups.verify.item_head import ITEM_HEAD_FILE, ItemHead, item_line_ends
from ups.verify.paths import ADAPTED_VERIFIER, ADAPTER_FILE, shipped_adapter_dir

ADAPTED_BASE = "smollm2"
"""The base model the adapted verifier's adapter was trained on."""

if TYPE_CHECKING:
    import torch

    from ups.verify.backends.decoder import LlamaDecoder

    Drafted = list[tuple[int, torch.Tensor]]
    """Drafted tokens fed behind the chosen one, each with the logits after it."""


@dataclass(frozen=True)
class Generation:
    """A decoded reply. ``finish_reason`` is ``"stop"`` (end token or stop sequence) or
    ``"length"`` (``max_tokens`` reached)."""

    text: str
    tokens: tuple[GeneratedToken, ...]
    prompt_tokens: int
    finish_reason: str
    stopped_by_text: bool = False
    """True when a stop sequence (rather than the end-of-turn token) ended the reply."""

    @property
    def completion_tokens(self) -> int:
        """Tokens the model produced, the end-of-turn token included (as APIs bill them)."""
        ended_by_token = self.finish_reason == "stop" and not self.stopped_by_text
        return len(self.tokens) + int(ended_by_token)


class LocalModel:
    """A causal language model and its tokenizer, used one request at a time."""

    def __init__(
        self,
        name: str,
        decoder: LlamaDecoder,
        tokenizer: Any,
        *,
        reference: Any = None,
        item_head: ItemHead | None = None,
        intent_head: IntentReader | None = None,
    ) -> None:
        import torch

        self.name = name
        self.item_head = item_head
        self.intent_head = intent_head
        self._decoder = decoder
        self._model = reference
        """The ``transformers`` model the weights were loaded into, kept for a float32 load
        only, as the reference implementation that tests compare against: the decoder uses its
        tensors in place, so keeping it costs no weight memory. ``None`` otherwise."""
        self._tokenizer = tokenizer
        self._lock = threading.Lock()
        self._vocabulary: list[str] | None = None
        self._spellings: dict[str, tuple[int, ...]] | None = None
        self._end_ids = frozenset(int(i) for i in tokenizer.all_special_ids)
        self.context_length = decoder.shape.max_positions
        self.model_seconds = 0.0
        """Cumulative wall time spent inside forward passes (for overhead measurements)."""
        self.drafting: DraftSettings | None = (
            DraftSettings() if decoder.dtype == torch.float32 else None
        )
        """How greedy replies look up drafts to check several tokens per pass; None decodes
        one token per pass. Either way the reply is the greedy one, up to the rounding of a
        pass over several positions: within 2e-6 in float32, but in bfloat16 up to 0.16 in a
        reply branch's log-probability, enough to reorder near ties, so a bfloat16 model
        decodes one token per pass unless this is set."""
        self._torch = torch

    @classmethod
    def load(
        cls,
        name_or_path: str,
        *,
        cache_dir: Path | None = None,
        dtype: str = "float32",
        adapter: Path | None = None,
        item_head: Path | None = None,
        intent_head: Path | None = None,
    ) -> LocalModel:
        """Load from the safetensors copy, converting the GGUF file on first use.

        ``dtype`` is the type of the decoder's projection weights (see
        :mod:`~ups.verify.backends.decoder` for what stays in float32). ``adapter`` is a LoRA
        adapter merged into the float32 weights before any conversion (see
        :func:`~ups.verify.backends.weights.merge_lora`, which raises
        :class:`~ups.verify.backends.weights.AdapterError` for a file that does not fit). Both
        become part of :attr:`name`, so the response cache keeps their replies apart, as does
        ``item_head`` (an :class:`~ups.verify.item_head.ItemHead` file for
        :meth:`item_distribution`) and ``intent_head`` (an
        :class:`~ups.verify.intent_head.IntentHead` or ``IntentHeadEnsemble`` file for
        :meth:`intent_distribution`).
        """
        import torch
        from transformers import AutoModelForCausalLM, AutoTokenizer

        from ups.verify.backends.decoder import DTYPES, LlamaDecoder

        if dtype not in DTYPES:
            raise ValueError(f"unknown dtype {dtype!r}: use one of {', '.join(DTYPES)}")
        source = resolve_source(name_or_path)
        directory = converted_dir(source, cache_dir)
        tokenizer = AutoTokenizer.from_pretrained(directory)
        model: Any = AutoModelForCausalLM.from_pretrained(directory, dtype=torch.float32)
        model.eval()
        if adapter is not None:
            merge_lora(model, adapter)
        decoder = LlamaDecoder.from_state_dict(model.config, model.state_dict(), DTYPES[dtype])
        name = variant_name(source.name, dtype, adapter, item_head, intent_head)
        items = None if item_head is None else ItemHead.load(item_head)
        intents = None if intent_head is None else load_intent_reader(intent_head)
        # a bfloat16 decoder holds converted copies: the float32 model is dropped here
        reference = model if dtype == "float32" else None
        return cls(
            name, decoder, tokenizer, reference=reference, item_head=items, intent_head=intents
        )

    # --- tokens -----------------------------------------------------------------------------

    def encode(self, prompt: Prompt) -> list[int]:
        """Token ids of a prompt; a chat goes through the model's chat template."""
        if isinstance(prompt, str):
            ids = self._tokenizer.encode(prompt, add_special_tokens=False)
        else:
            if not prompt:
                raise ValueError("a chat prompt needs at least one message")
            encoded = self._tokenizer.apply_chat_template(
                [m.to_dict() for m in prompt], add_generation_prompt=True, return_dict=True
            )
            ids = encoded["input_ids"]
        if not ids:
            raise ValueError("the prompt is empty")
        return [int(i) for i in ids]

    def decode(self, ids: Sequence[int]) -> str:
        return str(self._tokenizer.decode(list(ids), skip_special_tokens=True))

    def _vocab(self) -> list[str]:
        """The text of every token id, decoded once (about 0.1 s for a 50k vocabulary)."""
        if self._vocabulary is None:
            self._vocabulary = [
                str(self._tokenizer.decode([i])) for i in range(len(self._tokenizer))
            ]
        return self._vocabulary

    def candidate_token_ids(self, candidate: str) -> tuple[int, ...]:
        """Every vocabulary token that spells ``candidate`` up to surrounding whitespace."""
        if self._spellings is None:
            spellings: dict[str, list[int]] = {}
            for index, text in enumerate(self._vocab()):
                spellings.setdefault(text.strip(), []).append(index)
            self._spellings = {text: tuple(ids) for text, ids in spellings.items()}
        ids = self._spellings.get(candidate, ())
        if not ids:
            raise ValueError(
                f"candidate {candidate!r} is not a single token of {self.name}'s vocabulary; "
                "choice_distribution scores single-token continuations such as option letters"
            )
        return ids

    # --- forward passes ---------------------------------------------------------------------

    def _prefill(self, ids: Sequence[int], reserve: int) -> torch.Tensor:
        start = time.perf_counter()
        logits = self._decoder.prefill(ids, reserve=reserve)
        self.model_seconds += time.perf_counter() - start
        return logits

    def _step(self, token: int) -> torch.Tensor:
        start = time.perf_counter()
        logits = self._decoder.step(token)
        self.model_seconds += time.perf_counter() - start
        return logits

    def _extend(self, tokens: Sequence[int]) -> torch.Tensor:
        start = time.perf_counter()
        logits = self._decoder.extend(tokens)
        self.model_seconds += time.perf_counter() - start
        return logits

    def _advance(
        self,
        token: int,
        pending: Drafted,
        sequence: Sequence[int],
        sources: Sequence[Sequence[int]] | None,
        room: int,
    ) -> tuple[torch.Tensor, Drafted]:
        """Feed the chosen ``token`` (the last of ``sequence``) and return the logits after
        it, with the drafted tokens already fed behind it and the logits after each.

        A draft that guessed ``token`` was already fed, so its logits are used as they are;
        one that did not is dropped from the cache. Then, unless ``sources`` is None (no
        drafting) or drafting is off, a new draft of at most ``room`` tokens is looked up (see
        :mod:`~ups.verify.backends.drafting`) and checked together with ``token`` in one pass.
        """
        if pending and pending[0][0] == token:
            return pending[0][1], pending[1:]
        self._drop(pending)
        draft = []
        if sources is not None and self.drafting is not None:
            draft = draft_continuation(sequence, sources, limit=room, settings=self.drafting)
        if not draft:
            return self._step(token), []
        rows = self._extend([token, *draft])
        return rows[0], list(zip(draft, rows[1:], strict=True))

    def _drop(self, pending: Drafted) -> None:
        """Forget drafted tokens that were fed but not chosen."""
        if pending:
            self._decoder.rewind(self._decoder.length - len(pending))

    def _check_length(self, prompt_tokens: int, new_tokens: int) -> None:
        if prompt_tokens + new_tokens > self.context_length:
            raise ValueError(
                f"prompt of {prompt_tokens} tokens plus {new_tokens} new tokens exceeds "
                f"{self.name}'s context of {self.context_length} tokens; shorten the prompt"
            )

    def next_token_logprobs(self, prompt: Prompt) -> tuple[torch.Tensor, int]:
        """Log-softmax over the vocabulary of the token after ``prompt``, and its length."""
        ids = self.encode(prompt)
        self._check_length(len(ids), 1)
        with self._lock:
            logits = self._prefill(ids, len(ids))
        return self._torch.log_softmax(logits, dim=-1), len(ids)

    def choice_distribution(self, prompt: Prompt, candidates: Sequence[str]) -> ChoiceDistribution:
        names = check_candidates(candidates)
        token_ids = [self.candidate_token_ids(c) for c in names]
        logprobs, prompt_tokens = self.next_token_logprobs(prompt)
        values = tuple(logsumexp([float(logprobs[i]) for i in ids]) for ids in token_ids)
        return ChoiceDistribution(names, values, prompt_tokens=prompt_tokens)

    def _read_states(
        self, prompt: Prompt, ends: Sequence[int], blocks: int, span: tuple[int, int] | None = None
    ) -> tuple[npt.NDArray[Any], npt.NDArray[Any] | None]:
        """The residual stream after ``blocks`` blocks at the tokens holding the characters
        ``ends`` of the prompt's last message, and its mean over the tokens inside the
        character ``span`` of that message (None without one).

        Attention is causal, so nothing after the last of them changes these states: the
        prompt goes through the blocks only up to there (the reply format that follows the
        items in the verifier's prompts is a third of their tokens)."""
        text = prompt if isinstance(prompt, str) else self._chat_text(prompt)
        content = prompt if isinstance(prompt, str) else prompt[-1].content
        offset = text.rfind(content)
        if offset < 0:
            raise RuntimeError(f"{self.name}: the chat template does not keep the message verbatim")
        encoded = self._tokenizer(text, add_special_tokens=False, return_offsets_mapping=True)
        ids = [int(i) for i in encoded["input_ids"]]
        if ids != self.encode(prompt):
            raise RuntimeError(f"{self.name}: the chat text does not tokenize as the chat does")
        spans = encoded["offset_mapping"]
        positions = [
            max(k for k, (start, _) in enumerate(spans) if start <= offset + end) for end in ends
        ]
        inside: list[int] = []
        if span is not None:
            first, last = offset + span[0], offset + span[1]
            inside = [k for k, (a, b) in enumerate(spans) if first <= a and b <= last and a < b]
            if not inside:
                raise ValueError(f"the span {span} of the prompt holds no whole token")
        self._check_length(len(ids), 0)
        with self._lock:
            start = time.perf_counter()
            hidden = self._decoder.hidden_states(ids[: max(positions + inside) + 1], blocks)
            self.model_seconds += time.perf_counter() - start
        mean = hidden[inside].mean(dim=0).numpy() if inside else None
        return hidden[positions].numpy(), mean

    def item_features(self, prompt: Prompt, labels: Sequence[str], blocks: int) -> npt.NDArray[Any]:
        """The residual stream after ``blocks`` blocks at the end of each item line ``A) ...``
        of the prompt's last message (``[items, hidden]``)."""
        content = prompt if isinstance(prompt, str) else prompt[-1].content
        states, _ = self._read_states(prompt, item_line_ends(content, labels), blocks)
        return states

    def intent_features(
        self, prompt: Prompt, instruction: str, labels: Sequence[str], blocks: int
    ) -> IntentFeatures:
        """What the intent head reads: the mean state of ``instruction``'s tokens (its first
        occurrence in the prompt's last message) and the state at the end of each item line."""
        content = prompt if isinstance(prompt, str) else prompt[-1].content
        at = content.find(instruction)
        if not instruction.strip() or at < 0:
            raise ValueError("the prompt's last message does not quote the instruction")
        lines, mean = self._read_states(
            prompt, item_line_ends(content, labels), blocks, (at, at + len(instruction))
        )
        assert mean is not None
        return IntentFeatures(mean.astype("float32"), lines.astype("float32"))

    def _chat_text(self, messages: Sequence[Message]) -> str:
        return str(
            self._tokenizer.apply_chat_template(
                [m.to_dict() for m in messages], add_generation_prompt=True, tokenize=False
            )
        )

    def item_distribution(self, prompt: Prompt, candidates: Sequence[str]) -> ChoiceDistribution:
        """Log-probabilities that each listed item is the answer, read by the item head."""
        if self.item_head is None:
            raise NotSupportedError(f"{self.name} has no item head to read listed items with")
        names = check_candidates(candidates)
        features = self.item_features(prompt, names, self.item_head.blocks)
        logprobs = self.item_head.log_probabilities(features)
        prompt_tokens = len(self.encode(prompt))
        return ChoiceDistribution(
            names, tuple(float(v) for v in logprobs), prompt_tokens=prompt_tokens
        )

    def intent_distribution(
        self, prompt: Prompt, instruction: str, candidates: Sequence[str]
    ) -> ChoiceDistribution:
        """Log-probabilities of each listed intent given ``instruction``, by the intent head."""
        if self.intent_head is None:
            raise NotSupportedError(f"{self.name} has no intent head to read intents with")
        names = check_candidates(candidates)
        features = self.intent_features(prompt, instruction, names, self.intent_head.blocks)
        probs = self.intent_head.probabilities(features)
        return ChoiceDistribution(
            names,
            tuple(math.log(p) if p > 0 else -math.inf for p in probs),
            prompt_tokens=len(self.encode(prompt)),
        )

    def generate(
        self,
        prompt: Prompt,
        *,
        temperature: float = 0.0,
        max_tokens: int = 256,
        stop: Sequence[str] = (),
        seed: int | None = None,
        top_logprobs: int = 0,
    ) -> Generation:
        """Decode a reply token by token with a key-value cache.

        Sampling (``temperature > 0``) draws from a generator seeded with ``seed``, which is
        then required: the same seed gives the same reply. Reported log-probabilities are those
        of the model's untempered distribution, as OpenAI-compatible servers report them.
        A greedy reply checks drafts copied from the prompt and itself several tokens per pass.
        """
        stops = check_sampling(temperature, max_tokens, stop, top_logprobs)
        if temperature > 0 and seed is None:
            raise ValueError("sampling with temperature > 0 needs a seed, for reproducibility")
        ids = self.encode(prompt)
        self._check_length(len(ids), max_tokens)
        torch = self._torch
        generator = None
        if temperature > 0:
            generator = torch.Generator().manual_seed(int(seed))  # type: ignore[arg-type]
        generated: list[int] = []
        tokens: list[GeneratedToken] = []
        text, finish, stopped = "", "length", False
        sources: tuple[()] | None = () if generator is None else None
        pending: Drafted = []
        with self._lock, torch.inference_mode():
            logits = self._prefill(ids, len(ids) + max_tokens)
            for _ in range(max_tokens):
                logprobs = torch.log_softmax(logits, dim=-1)
                if generator is None:
                    token = int(torch.argmax(logits))
                else:
                    weights = torch.softmax(logits / temperature, dim=-1)
                    token = int(torch.multinomial(weights, 1, generator=generator))
                if token in self._end_ids:
                    finish = "stop"
                    break
                generated.append(token)
                tokens.append(self._token_record(token, logprobs, top_logprobs))
                text, stopped = truncate_at_stop(self.decode(generated), stops)
                if stopped:
                    finish = "stop"
                    break
                if len(generated) == max_tokens:
                    break
                room = max_tokens - len(generated) - 1
                logits, pending = self._advance(token, pending, [*ids, *generated], sources, room)
            self._drop(pending)
        return Generation(text, tuple(tokens), len(ids), finish, stopped_by_text=stopped)

    def reply_branches(
        self, prompt: Prompt, *, max_tokens: int, min_probability: float, max_branches: int
    ) -> ReplyBranches:
        """The greedy reply and its likeliest one-token deviations, each decoded greedily to
        its end (see :class:`~ups.verify.backends.base.ReplyBranches`).

        Every end-of-turn token counts as one "end" choice, so stopping early is a deviation
        like any other (a list that ends after its first item, say). Deviations are ranked by
        the probability of the greedy prefix times the deviating token, before they are
        decoded.
        """
        check_branching(max_tokens, min_probability, max_branches)
        ids = self.encode(prompt)
        self._check_length(len(ids), max_tokens)
        floor = math.log(min_probability)
        replies: dict[str, float] = {}
        decoded = 0
        with self._lock, self._torch.inference_mode():
            greedy = self._greedy_path(ids, max_tokens, floor)
            decoded += len(greedy.tokens)
            replies[self.decode(greedy.tokens)] = greedy.logprob
            deviations = sorted(
                (
                    (greedy.prefix_logprob(step) + logprob, step, token)
                    for step, alternatives in enumerate(greedy.alternatives)
                    for token, logprob in alternatives
                ),
                reverse=True,
            )[:max_branches]
            for start, step, token in deviations:
                prefix = list(greedy.tokens[:step])
                if token == _END:
                    text, logprob = self.decode(prefix), start
                else:
                    rest = self._branch_path(
                        ids, [*prefix, token], max_tokens - step - 1, greedy.tokens
                    )
                    decoded += len(rest.tokens) + 1
                    text, logprob = (
                        self.decode([*prefix, token, *rest.tokens]),
                        start + rest.logprob,
                    )
                known = replies.get(text)
                replies[text] = logprob if known is None else logsumexp([known, logprob])
        return ReplyBranches(
            tuple(replies),
            tuple(replies.values()),
            prompt_tokens=len(ids),
            completion_tokens=decoded,
        )

    def _greedy_path(self, ids: Sequence[int], budget: int, floor: float | None) -> _GreedyPath:
        """Greedy decoding of up to ``budget`` tokens after ``ids``; with a ``floor``, the
        tokens (and the end of turn) whose log-probability reached it at each step."""
        logits = self._prefill(ids, len(ids) + max(budget, 1))
        return self._greedy_from(logits, budget, floor, ids, ())

    def _branch_path(
        self, ids: Sequence[int], start: Sequence[int], budget: int, greedy: Sequence[int]
    ) -> _GreedyPath:
        """Greedy decoding of up to ``budget`` tokens after the prompt ``ids`` and the reply's
        ``start``, continuing the request's cached sequence: it keeps what ``start`` shares
        with it and feeds the rest in one pass, instead of prefilling the whole prompt again
        for every branch. Drafts are copied from the ``greedy`` reply first, which a branch
        mostly repeats."""
        if budget <= 0:
            return _GreedyPath((), (), ())
        target = [*ids, *start]
        cached = self._decoder.tokens
        shared = next(
            (i for i, (a, b) in enumerate(zip(cached, target, strict=False)) if a != b),
            min(len(cached), len(target)),
        )
        if shared < len(ids):
            raise RuntimeError("a reply branch continues its own prompt: decode the reply first")
        self._decoder.rewind(min(shared, len(target) - 1))
        missing = target[self._decoder.length :]
        logits = self._step(missing[0]) if len(missing) == 1 else self._extend(missing)[-1]
        return self._greedy_from(logits, budget, None, target, (greedy,))

    def _greedy_from(
        self,
        logits: torch.Tensor,
        budget: int,
        floor: float | None,
        sequence: Sequence[int],
        sources: Sequence[Sequence[int]],
    ) -> _GreedyPath:
        """:meth:`_greedy_path` from the logits of its first token on, after ``sequence``
        (the cached tokens), with drafts copied from ``sources`` and the sequence itself."""
        torch = self._torch
        end_ids = sorted(self._end_ids)
        tokens: list[int] = []
        chosen: list[float] = []
        alternatives: list[tuple[tuple[int, float], ...]] = []
        pending: Drafted = []
        for step in range(budget):
            logprobs = torch.log_softmax(logits, dim=-1)
            end = float(torch.logsumexp(logprobs[end_ids], dim=0))
            token = int(torch.argmax(logits))
            finished = token in self._end_ids
            chosen.append(end if finished else float(logprobs[token]))
            if floor is not None:
                found = [
                    (int(i), float(logprobs[i]))
                    for i in torch.nonzero(logprobs >= floor).flatten().tolist()
                    if int(i) != token and int(i) not in self._end_ids
                ]
                if not finished and end >= floor:
                    found.append((_END, end))
                alternatives.append(tuple(found))
            if finished:
                break
            tokens.append(token)
            if step + 1 < budget:
                logits, pending = self._advance(
                    token, pending, [*sequence, *tokens], sources, budget - step - 2
                )
        self._drop(pending)
        return _GreedyPath(tuple(tokens), tuple(chosen), tuple(alternatives))

    def _token_record(self, token: int, logprobs: torch.Tensor, k: int) -> GeneratedToken:
        vocab = self._vocab()
        top: tuple[tuple[str, float], ...] = ()
        if k > 0:
            values, indices = self._torch.topk(logprobs, k)
            top = tuple((vocab[int(i)], float(v)) for v, i in zip(values, indices, strict=True))
        return GeneratedToken(vocab[token], float(logprobs[token]), top)


_END = -1
"""The end of turn as one choice among the next tokens (every end token together)."""


@dataclass(frozen=True)
class _GreedyPath:
    """A greedy decoding: its tokens, the log-probability of each choice made (the last one
    the end of turn, when it ended), and per step the alternatives that reached the floor."""

    tokens: tuple[int, ...]
    chosen: tuple[float, ...]
    alternatives: tuple[tuple[tuple[int, float], ...], ...]

    @property
    def logprob(self) -> float:
        return math.fsum(self.chosen)

    def prefix_logprob(self, step: int) -> float:
        return math.fsum(self.chosen[:step])


def variant_name(base: str, dtype: str, adapter: Path | None, *heads: Path | None) -> str:
    """The model's name with what changes its replies: ``smollm2``, ``smollm2@bfloat16``,
    ``smollm2+<adapter>-<sha256 prefix>`` (and ``+<head>-<prefix>`` for each head file). The
    response cache is keyed by it."""
    name = base
    for part in (adapter, *heads):
        if part is not None:
            name += f"+{part.stem}-{file_sha256(part)[:12]}"
    if dtype != "float32":
        name += f"@{dtype}"
    return name


_LOADED: dict[tuple[str, Path | None, str, Path | None, Path | None, Path | None], LocalModel] = {}
_LOADING = threading.Lock()


def shared_local_model(
    name_or_path: str,
    *,
    cache_dir: Path | None = None,
    dtype: str = "float32",
    adapter: Path | None = None,
) -> LocalModel:
    """The process-wide instance of a local model, loaded on first use.

    ``ups-verifier`` names the adapted verifier: the base model with the adapter that ships in
    the package merged in. It runs in float32 unless asked otherwise, although its base was held
    in bfloat16 in training: on the dev split (``benchmarks/bench_verifier_dev.py``) both give
    the same most likely option in every group of queries, and float32 is 2.5-7x faster on CPUs
    without native bfloat16 (which then emulate it), while bfloat16 wins only on those with.
    """
    item_head = intent_head = None
    if name_or_path == ADAPTED_VERIFIER:
        adapter = shipped_adapter_dir() / ADAPTER_FILE
        item_head, intent_head = (
            path if path.is_file() else None
            for path in (shipped_adapter_dir() / f for f in (ITEM_HEAD_FILE, INTENT_HEAD_FILE))
        )
        if not adapter.is_file():
            raise FileNotFoundError(
                f"the adapter of local:{ADAPTED_VERIFIER} is not at {adapter}: train it with "
                f"`ups train-verifier --export {adapter.parent}`"
            )
        name_or_path = ADAPTED_BASE
    key = (name_or_path, cache_dir, dtype, adapter, item_head, intent_head)
    with _LOADING:
        if key not in _LOADED:
            _LOADED[key] = LocalModel.load(
                name_or_path,
                cache_dir=cache_dir,
                dtype=dtype,
                adapter=adapter,
                item_head=item_head,
                intent_head=intent_head,
            )
        return _LOADED[key]


def set_torch_threads(threads: int) -> None:
    """Set torch's intra-op threads (process-wide). One is the default: these machines are
    shared, and busy-waiting OpenMP threads stall badly when the other core is busy."""
    import torch

    if threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    torch.set_num_threads(threads)


class LocalBackend:
    """:class:`LocalModel` behind the :class:`~ups.verify.backends.base.Backend` protocol."""

    def __init__(self, model: LocalModel, *, spec: str | None = None) -> None:
        self._model = model
        self._name = spec or f"local:{model.name}"

    @classmethod
    def open(
        cls,
        name_or_path: str = "smollm2",
        *,
        threads: int = 1,
        cache_dir: Path | None = None,
        dtype: str = "float32",
        adapter: Path | None = None,
    ) -> LocalBackend:
        """The shared model behind a backend named ``local:<name_or_path>``; ``dtype`` and
        ``adapter`` are as in :meth:`LocalModel.load` and show in :attr:`model`."""
        set_torch_threads(threads)
        model = shared_local_model(name_or_path, cache_dir=cache_dir, dtype=dtype, adapter=adapter)
        return cls(model, spec=str(BackendSpec("local", name_or_path, dtype=dtype)))

    @property
    def name(self) -> str:
        return self._name

    @property
    def model(self) -> str:
        return self._model.name

    @property
    def local_model(self) -> LocalModel:
        return self._model

    def complete(
        self,
        prompt: Prompt,
        *,
        temperature: float = 0.0,
        max_tokens: int = 256,
        stop: Sequence[str] = (),
        seed: int | None = None,
        top_logprobs: int = 0,
    ) -> Completion:
        generation = self._model.generate(
            prompt,
            temperature=temperature,
            max_tokens=max_tokens,
            stop=stop,
            seed=seed,
            top_logprobs=top_logprobs,
        )
        return Completion(
            text=generation.text,
            prompt_tokens=generation.prompt_tokens,
            completion_tokens=generation.completion_tokens,
            finish_reason=generation.finish_reason,
            tokens=generation.tokens if top_logprobs else (),
        )

    def choice_distribution(self, prompt: Prompt, candidates: Sequence[str]) -> ChoiceDistribution:
        return self._model.choice_distribution(prompt, candidates)

    @property
    def reads_items(self) -> bool:
        return self._model.item_head is not None

    def item_distribution(self, prompt: Prompt, candidates: Sequence[str]) -> ChoiceDistribution:
        return self._model.item_distribution(prompt, candidates)

    @property
    def reads_intents(self) -> bool:
        return self._model.intent_head is not None

    def intent_distribution(
        self, prompt: Prompt, instruction: str, candidates: Sequence[str]
    ) -> ChoiceDistribution:
        return self._model.intent_distribution(prompt, instruction, candidates)

    @property
    def branches_replies(self) -> bool:
        return True

    def reply_branches(
        self, prompt: Prompt, *, max_tokens: int, min_probability: float, max_branches: int
    ) -> ReplyBranches:
        return self._model.reply_branches(
            prompt,
            max_tokens=max_tokens,
            min_probability=min_probability,
            max_branches=max_branches,
        )
