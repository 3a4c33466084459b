"""What both language-space baselines share: keys, episode budget, rollout metric, feedback
text, proposal checks and per-key results (:class:`KeyResult`, what every adapter's
:class:`KeyOptimizer` returns).

- **Keys** (:func:`build_keys`): the unit that owns one optimised text. ``template``: one
  command template per task (``{target}`` / ``{object}`` are filled from the names the
  episode's instruction uses); ``instruction``: one literal command per distinct
  instruction (task + target name); ``episode``: one literal command per episode
  (per-instance, test-time optimisation when run on the evaluation episodes).
- **Budget** (:class:`EpisodeBudget`): counts every rollout *requested* from the rollout
  engine — cache hits included — because GRPO's budget counts the rollouts it requests.
  A request that would overrun raises :class:`BudgetExhausted` before anything runs, so
  ``used <= total`` always holds.
- **Metric** (:class:`EpisodeScorer`): rollout success of a command on episodes (the
  engine's ``run``), with the failure text the reflective methods read
  (:func:`feedback_text`, built on :func:`grounder.rollout.failure_mode`).
- **Proposals** (:func:`check_proposal`): a reflection LM may emit noise (the tiny
  random-init grounder always does). A proposal is used only if its method's own tags or
  the ``<answer>`` contract deliver a clean short command; otherwise it is counted as
  garbage and the optimiser keeps its previous best command.
"""

from __future__ import annotations

import string
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

from grounder.envs.spec import EpisodeSpec
from grounder.policy.contract import approx_tokens, clean_command, is_valid, parse_completion

GRANULARITIES = ("template", "instruction", "episode")
SLOTS = ("target", "object")
MAX_PROPOSAL_TOKENS = 48  # one short sentence (pi0 truncates its prompt at 48 tokens)
POSITION_WORDS = {"left": "on the left", "center": "in the middle", "right": "on the right"}

# A rollout function has the engine's signature: (specs, commands, sampling_seeds) -> results
# with the RolloutResult flags (success, success_any, grasped_any, on_wrong_target_any,
# grasped_wrong_object). Tests pass fakes; the CLI passes ``RolloutEngine.run``.
RunFn = Callable[[Sequence[EpisodeSpec], Sequence[str], Any], list[Any]]


# ---- keys ----------------------------------------------------------------------------------
@dataclass
class KeyData:
    """One optimisation unit: its key, the text it starts from and its episodes.

    ``train`` feeds the method's steps (TextGrad's minibatches, GEPA's reflection
    minibatches); ``val`` scores candidates (TextGrad's validation-revert, GEPA's Pareto
    set). Both come from the optimisation split, on disjoint seeds (``episode``: one
    episode serves as both).
    """

    key: str
    task: str
    granularity: str
    seed_text: str
    train: list[EpisodeSpec]
    val: list[EpisodeSpec]
    instruction: str | None = None
    episode_id: str | None = None


def key_of(spec: EpisodeSpec, granularity: str) -> str:
    """The key that owns the command of ``spec``'s episode."""
    if granularity == "template":
        return spec.task
    if granularity == "instruction":
        return f"{spec.task}|{spec.instruction}"
    if granularity == "episode":
        return spec.episode_id
    raise ValueError(f"unknown granularity {granularity!r}; choose {', '.join(GRANULARITIES)}")


def slot_values(spec: EpisodeSpec) -> dict[str, str]:
    """Template slots: the names the episode's instruction uses (no hidden ground truth)."""
    return {"target": spec.target.name, "object": spec.source.name}


def seed_text_for(spec: EpisodeSpec, granularity: str) -> str:
    """Starting text of a key: the benchmark template (``template``) or the instruction."""
    if granularity == "template":
        from grounder.envs.tasks import task_info

        return task_info(spec.task).template
    return spec.instruction


def render(text: str, spec: EpisodeSpec, granularity: str) -> str:
    """The command the VLA receives for ``spec`` under the key's ``text``."""
    if granularity != "template":
        return text
    return text.format_map(slot_values(spec))


def build_keys(tasks: Sequence[str], granularity: str, starts: dict[str, str], *,
               split: str = "train", episodes: int = 8, val_episodes: int = 4,
               first_seed: int = 0, patience: int = 200, max_seeds: int = 20_000
               ) -> list[KeyData]:
    """The keys of ``tasks`` with their train / val episodes (``starts``: family -> start).

    ``template``: val = seeds ``first_seed ..+val_episodes``, train = the next
    ``episodes`` seeds. ``instruction``: seeds are scanned upwards and bucketed by
    instruction (val first, then train) until every instruction seen has full buckets and
    ``patience`` seeds in a row brought no new one. ``episode``: ``episodes`` keys per task,
    seeds ``first_seed ..``; each episode is its own train and val set.
    """
    from grounder.envs import sample_spec, task_info

    if granularity not in GRANULARITIES:
        raise ValueError(f"unknown granularity {granularity!r}; choose "
                         f"{', '.join(GRANULARITIES)}")
    keys: list[KeyData] = []
    for task in tasks:
        start = starts[task_info(task).family]

        def spec(seed: int, task: str = task, start: str = start) -> EpisodeSpec:
            return sample_spec(task, seed, split, start)

        if granularity == "template":
            val = [spec(first_seed + i) for i in range(val_episodes)]
            train = [spec(first_seed + val_episodes + i) for i in range(episodes)]
            keys.append(KeyData(task, task, granularity, seed_text_for(val[0], granularity),
                                train, val))
        elif granularity == "episode":
            for i in range(episodes):
                s = spec(first_seed + i)
                keys.append(KeyData(s.episode_id, task, granularity, s.instruction, [s], [s],
                                    instruction=s.instruction, episode_id=s.episode_id))
        else:
            buckets: dict[str, tuple[list[EpisodeSpec], list[EpisodeSpec]]] = {}
            quiet = 0
            for seed in range(first_seed, first_seed + max_seeds):
                s = spec(seed)
                new = s.instruction not in buckets
                val, train = buckets.setdefault(s.instruction, ([], []))
                if len(val) < val_episodes:
                    val.append(s)
                elif len(train) < episodes:
                    train.append(s)
                quiet = 0 if new else quiet + 1
                full = all(len(v) >= val_episodes and len(t) >= episodes
                           for v, t in buckets.values())
                if full and quiet >= patience:
                    break
            for instruction, (val, train) in buckets.items():
                keys.append(KeyData(key_of(val[0], granularity), task, granularity,
                                    instruction, train or list(val), val,
                                    instruction=instruction))
    return keys


# ---- budget --------------------------------------------------------------------------------
class BudgetExhausted(RuntimeError):
    """A rollout request would overrun the episode budget (nothing was run)."""


@dataclass
class EpisodeBudget:
    """Rollouts requested so far against a limit; optionally a share of a parent budget.

    Every rollout requested counts (engine cache hits too): that is how GRPO's budget is
    counted, so both sides pay the same for re-scoring a command on an episode.
    """

    total: int
    used: int = 0
    parent: EpisodeBudget | None = None
    refused: int = 0

    @property
    def remaining(self) -> int:
        """Rollouts still allowed (the parent's limit included)."""
        own = self.total - self.used
        return own if self.parent is None else min(own, self.parent.remaining)

    def can(self, n: int) -> bool:
        """Whether ``n`` more rollouts fit."""
        return n <= self.remaining

    def charge(self, n: int) -> None:
        """Book ``n`` rollouts (raises :class:`BudgetExhausted`, booking nothing, if they
        do not fit)."""
        if not self.can(n):
            self.refused += 1
            raise BudgetExhausted(f"{n} rollouts requested, {self.remaining} left of the "
                                  f"budget")
        self.used += n
        if self.parent is not None:
            self.parent.used += n

    def share(self, total: int) -> EpisodeBudget:
        """A child budget of at most ``total`` rollouts, booked here too."""
        return EpisodeBudget(total=total, parent=self)


# ---- feedback ------------------------------------------------------------------------------
def _where(item: Any) -> str:
    return POSITION_WORDS.get(item.position, f"at {item.position}")


def _thing(item: Any) -> str:
    noun = "board" if item.kind == "board" else item.name.split()[-1]
    return f"the {noun} showing a {item.description}" if item.kind == "board" else (
        f"the {item.description} ({noun})" if item.kind == "plate" else f"the {item.description}")


def feedback_text(result: Any, metric: str = "final") -> str:
    """What happened in one rollout, in words a reflection LM can act on.

    Built from the rollout's flags (:func:`grounder.rollout.failure_mode`) and
    the episode's ground truth — e.g. "the robot put the carrot on the wrong board; the
    target was the board showing a black fan of curved bars above a dot, in the middle".
    """
    from grounder.rollout import failure_mode

    spec = result.spec
    src = spec.source.name if spec.family == "vl_think" else spec.source.description
    target = f"{_thing(spec.target)}, {_where(spec.target)}"
    ok = result.success_any if metric == "any_step" else result.success
    if ok:
        return f"success: the robot put the {src} on the target ({target})"
    if result.success_any:  # final-step metric: it got there but did not stay
        return (f"failure: the robot put the {src} on the target ({target}) but it did not "
                "stay there until the end")
    mode = failure_mode(result)
    if mode == "wrong_target":
        wrong = "board" if spec.target.kind == "board" else "receptacle"
        return f"failure: the robot put the {src} on the wrong {wrong}; the target was {target}"
    if mode == "wrong_object":
        others = [i for i in spec.items if i.role == "distractor_object"]
        other = f" ({others[0].description}, {_where(others[0])})" if others else ""
        return (f"failure: the robot grasped the wrong object{other}; it should have picked "
                f"the {spec.source.description}, {_where(spec.source)}, and put it on {target}")
    if mode == "grasp_failed":
        return (f"failure: the robot never grasped the {src} ({spec.source.description}, "
                f"{_where(spec.source)})")
    return (f"failure: the robot held the {src} but did not place it on the target ({target}) "
            "before the episode ended")


# ---- the metric ----------------------------------------------------------------------------
@dataclass
class Outcome:
    """A command's result on one episode (over ``rollouts_per_episode`` rollouts)."""

    spec: EpisodeSpec
    command: str
    score: float
    feedback: str
    results: list[Any] = field(default_factory=list, repr=False)


class EpisodeScorer:
    """The metric of both methods: success of commands on episodes, booked on a budget.

    Args:
        run: the rollout function (``RolloutEngine.run``).
        budget: the key's :class:`EpisodeBudget`.
        metric: ``final`` (final-step success, the evaluator's default) or ``any_step``.
        rollouts_per_episode: rollouts per (episode, command); > 1 only makes sense with a
            sampling VLA (their seeds are shared by all candidates: common random numbers).
        sampling_seed: base seed of those rollouts (None = greedy / unseeded).
        history: list the per-call rows are appended to (see :meth:`__call__`).
        method / key: labels of the rows.
        val: the key's validation episodes (rows on them get phase ``val``).
        counter: optional callable returning the engine's simulated-episode count.
    """

    def __init__(self, run: RunFn, budget: EpisodeBudget, *, metric: str = "final",
                 rollouts_per_episode: int = 1, sampling_seed: int | None = None,
                 history: list[dict[str, Any]] | None = None, method: str = "",
                 key: str = "", val: Sequence[EpisodeSpec] = (),
                 counter: Callable[[], int] | None = None) -> None:
        self.run = run
        self.budget = budget
        self.metric = metric
        self.rollouts = rollouts_per_episode
        self.sampling_seed = sampling_seed
        self.history = history if history is not None else []
        self.method, self.key = method, key
        self.val_ids = {s.episode_id for s in val}
        self.counter = counter
        self.calls = 0
        self.best_val: float | None = None

    def __call__(self, specs: Sequence[EpisodeSpec], commands: Sequence[str], *,
                 phase: str | None = None, text: str | None = None) -> list[Outcome]:
        """Roll out ``commands[i]`` on ``specs[i]``; books ``len(specs) * rollouts`` first.

        Raises:
            BudgetExhausted: the request does not fit (nothing is run).
        """
        n = len(specs) * self.rollouts
        self.budget.charge(n)
        reps = range(self.rollouts)
        flat_specs = [s for s in specs for _ in reps]
        flat_cmds = [c for c in commands for _ in reps]
        seeds = None if self.sampling_seed is None else [
            self.sampling_seed * 1000 + r for _ in specs for r in reps]
        results = self.run(flat_specs, flat_cmds, seeds)
        out = []
        for i, (spec, command) in enumerate(zip(specs, commands)):
            rs = results[i * self.rollouts:(i + 1) * self.rollouts]
            wins = [bool(r.success_any if self.metric == "any_step" else r.success) for r in rs]
            if len(rs) == 1:
                fb = feedback_text(rs[0], self.metric)
            else:
                texts = Counter(feedback_text(r, self.metric) for r in rs)
                fb = f"succeeded {sum(wins)} of {len(rs)} times; " + "; ".join(
                    f"{k} ({v}x)" for k, v in texts.items())
            out.append(Outcome(spec, command, sum(wins) / len(wins), fb, list(rs)))
        self.calls += 1
        score = sum(o.score for o in out) / len(out) if out else 0.0
        if phase is None:
            ids = {s.episode_id for s in specs}
            phase = "val" if ids and ids <= self.val_ids else "train"
        if phase == "val":
            self.best_val = score if self.best_val is None else max(self.best_val, score)
        self.history.append({
            "method": self.method, "key": self.key, "call": self.calls, "phase": phase,
            "text": text if text is not None else (commands[0] if commands else ""),
            "score": score, "n_episodes": len(specs), "rollouts": n,
            "key_episodes_used": self.budget.used,
            "episodes_used": (self.budget.parent or self.budget).used,
            "simulated": self.counter() if self.counter else None,
            "best_val_so_far": self.best_val, "event": "eval"})
        return out

    def note(self, event: str, text: str = "") -> None:
        """Record an event without rollouts (e.g. a garbage proposal) in the history."""
        self.history.append({
            "method": self.method, "key": self.key, "call": self.calls, "phase": "proposal",
            "text": text, "score": None, "n_episodes": 0, "rollouts": 0,
            "key_episodes_used": self.budget.used,
            "episodes_used": (self.budget.parent or self.budget).used,
            "simulated": self.counter() if self.counter else None,
            "best_val_so_far": self.best_val, "event": event})


def mean_score(outcomes: Sequence[Outcome]) -> float:
    """Mean success of outcomes (0 for none)."""
    return sum(o.score for o in outcomes) / len(outcomes) if outcomes else 0.0


def report(outcomes: Sequence[Outcome]) -> str:
    """A rollout report: success rate, then one line per episode (instruction, command,
    what happened)."""
    lines = [f"success on {sum(o.score for o in outcomes):g} of {len(outcomes)} episodes"]
    for i, o in enumerate(outcomes, 1):
        lines.append(f"episode {i}: instruction '{o.spec.instruction}' -> command "
                     f"'{o.command}': {o.feedback}")
    return "\n".join(lines)


# ---- proposals -----------------------------------------------------------------------------
@dataclass(frozen=True)
class ProposalCheck:
    """Outcome of :func:`check_proposal`: ``text`` when usable, else ``reason``."""

    text: str | None
    reason: str  # ok, no_tags, empty, too_short, too_long, garbled, bad_slots, unchanged
    source: str | None = None  # method_tags or answer

    @property
    def ok(self) -> bool:
        """The proposal can be evaluated."""
        return self.text is not None


def _invalid_reason(text: str, granularity: str) -> str | None:
    if not is_valid(text):
        return "empty"
    words = [w for w in text.split() if any(ch.isalpha() for ch in w)]
    if len(words) < 2:
        return "too_short"
    if len(approx_tokens(text)) > MAX_PROPOSAL_TOKENS:
        return "too_long"
    visible = [ch for ch in text if not ch.isspace()]
    if sum(ch.isalpha() for ch in visible) < 0.6 * len(visible):
        return "garbled"  # mostly symbols: what a random-init LM writes
    if granularity == "template":
        try:  # unbalanced braces raise; every field must be a bare known slot
            fields = [(name, spec, conv) for _, name, spec, conv in string.Formatter().parse(text)
                      if name is not None]
        except ValueError:
            return "bad_slots"
        if any(name not in SLOTS or spec or conv for name, spec, conv in fields):
            return "bad_slots"
    return None


def check_proposal(raw: str | None, extracted: str | None, current: str,
                   granularity: str) -> ProposalCheck:
    """Decide whether a reflection LM's proposal is a usable command.

    ``extracted``: the text the method's own tags delivered (TextGrad's
    ``<IMPROVED_VARIABLE>``, GEPA's ``` block), or None when they were missing; the
    ``<answer>…</answer>`` contract on ``raw`` is the second chance. The text must then be
    one short clean sentence (and, for ``template`` keys, use only the ``{target}`` /
    ``{object}`` slots) and differ from ``current``.
    """
    candidates: list[tuple[str, str]] = []
    if extracted is not None:
        candidates.append(("method_tags", extracted))
    parsed = parse_completion(raw or "", "", mode="eval")
    if parsed.fallback is None:
        candidates.append(("answer", parsed.command))
    first_reason = "no_tags"
    for source, text in candidates:
        text = clean_command(text)
        reason = _invalid_reason(text, granularity)
        if reason is None:
            if text == current:
                return ProposalCheck(None, "unchanged", source)
            return ProposalCheck(text, "ok", source)
        if first_reason == "no_tags":
            first_reason = reason
    return ProposalCheck(None, first_reason)


# ---- results -------------------------------------------------------------------------------
@dataclass
class KeyResult:
    """What an adapter returns for one key.

    Attributes:
        text: the optimised text (the seed when nothing better was found).
        success: its measured success on the key's validation episodes.
        seed_success: the seed text's success there.
        episodes_used: rollouts this key requested.
        proposals: proposals the reflection LM made; ``garbage``: the unusable ones by
            reason; ``accepted`` / ``rejected``: usable ones kept / reverted.
        iterations: optimisation steps run.
        stop: why it stopped (``budget`` or ``done``).
    """

    key: str
    task: str
    granularity: str
    seed_text: str
    text: str
    success: float
    seed_success: float
    episodes_used: int
    proposals: int = 0
    garbage: dict[str, int] = field(default_factory=dict)
    accepted: int = 0
    rejected: int = 0
    iterations: int = 0
    stop: str = "budget"
    instruction: str | None = None
    episode_id: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def unscored(cls, data: KeyData) -> KeyResult:
        """``data``'s result before anything is scored: its seed text, success unknown
        (nan), no episodes used."""
        return cls(key=data.key, task=data.task, granularity=data.granularity,
                   seed_text=data.seed_text, text=data.seed_text, success=float("nan"),
                   seed_success=float("nan"), episodes_used=0, instruction=data.instruction,
                   episode_id=data.episode_id)

    @property
    def garbage_total(self) -> int:
        """Unusable proposals."""
        return sum(self.garbage.values())

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {**asdict(self), "garbage_total": self.garbage_total}


class KeyOptimizer(Protocol):
    """What an adapter's ``optimize_key(data, scorer, lm, ...)`` is (``grounder.baselines.
    optimize`` calls each method's through this one signature).

    Args:
        data: the key (seed text, train and validation episodes).
        scorer: the metric, booked on the key's budget.
        lm: the reflection LM (``str -> str``; :mod:`.lm`).
        minibatch: episodes per optimisation step (the method says which).
        seed: the method's seed.
        max_iterations: optional cap on the method's steps (the budget is the real limit).
        log_dir: a folder for the method's own log (None: none written).
    """

    def __call__(self, data: KeyData, scorer: EpisodeScorer, lm: Any, *, minibatch: int = 3,
                 seed: int = 0, max_iterations: int | None = None,
                 log_dir: str | Path | None = None) -> KeyResult: ...


def val_minimum(keys: Sequence[KeyData], rollouts_per_episode: int = 1) -> int:
    """Rollouts needed just to score every key's seed text on its validation episodes."""
    return sum(len(k.val) for k in keys) * rollouts_per_episode
