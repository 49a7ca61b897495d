"""The shift threshold chosen on one validation split and used on the others.

The shifting module fires when p^s_t exceeds a threshold (0.5 in the paper). The balanced shift
loss trains p^s for a 50 % prior whatever the rate of shifts among the training steps (10 % for
Self-Monitoring's sampled walks, 62 % for EnvDrop's teacher-forced ones), and under the agent's
own actions the probabilities drift further from the teacher-forced ones: 0.5 is then no
better founded than any other value. The threshold is a setting of evaluation, so it is chosen
as one: sweep it on a split whose numbers are not reported (``val_seen``), keep the one with the
best ``metric`` there, and evaluate the reported splits (``val_unseen``) with it.

``python -m fgr2r.eval ckpt=... threshold_sweep=[0.2,0.3,0.4,0.5,0.6,0.7,0.8,0.9]`` writes
``<run>/eval/<checkpoint>_threshold-<metric>-<split>/`` with the usual files of every evaluated
split and ``threshold_sweep.json`` (each threshold's metrics on the sweep split, and the choice).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from fgr2r.conf.schema import SWEEP_METRICS

PAPER_THRESHOLD = 0.5


@dataclass(frozen=True)
class ThresholdSweepOptions:
    """``thresholds`` tried on ``split``; the one with the highest ``metric`` is used."""

    thresholds: tuple[float, ...]
    split: str = "val_seen"
    metric: str = "sr"

    def __post_init__(self):
        if not self.thresholds:
            raise ValueError("threshold_sweep: no thresholds given")
        for t in self.thresholds:
            if not 0.0 <= t <= 1.0:
                raise ValueError(f"threshold_sweep: {t} is not a probability in [0, 1]")
        if self.metric not in SWEEP_METRICS:
            raise ValueError(f"sweep_metric: unknown '{self.metric}'; known: {', '.join(SWEEP_METRICS)}")
        if self.split == "test":
            raise ValueError("sweep_split: the test split has no ground truth to choose a threshold on")

    def folder_suffix(self) -> str:
        return f"_threshold-{self.metric}-{self.split}"


@dataclass(frozen=True)
class ThresholdSweep:
    """Each threshold's metrics on ``split`` (with the shift counts under ``shift``) and the choice."""

    split: str
    metric: str
    scores: dict[float, dict]
    chosen: float

    def as_dict(self) -> dict:
        return {"split": self.split, "metric": self.metric, "chosen": self.chosen,
                "scores": [{"threshold": t, **m} for t, m in sorted(self.scores.items())]}


def choose_threshold(scores: Mapping[float, Mapping[str, float]], metric: str,
                     reference: float = PAPER_THRESHOLD) -> float:
    """The threshold with the highest ``metric``; among equal ones the nearest to ``reference``
    (the paper's 0.5), then the lower."""
    if not scores:
        raise ValueError("choose_threshold: no scores")
    best = max(m[metric] for m in scores.values())
    return min((t for t, m in scores.items() if m[metric] == best), key=lambda t: (abs(t - reference), t))


def sweep_threshold(agent, env, items: Sequence, features, options: ThresholdSweepOptions,
                    batch_size: int = 64, feedback: str = "argmax", progress: bool = False,
                    log=print) -> ThresholdSweep:
    """Evaluate ``agent`` (with the module) on ``items`` of ``options.split`` at every threshold
    and choose one (:func:`choose_threshold`). The module's threshold is left at the choice."""
    import dataclasses

    from fgr2r.eval.evaluate import evaluate

    mod = agent.subinstr
    if mod is None:
        raise ValueError("threshold_sweep needs an agent with the sub-instruction module")
    scores: dict[float, dict] = {}
    for t in sorted({float(x) for x in options.thresholds}):
        mod.cfg = dataclasses.replace(mod.cfg, threshold=t)
        result = evaluate(agent, env, items, features, options.split, batch_size, feedback,
                          record_steps=False, progress=progress)
        scores[t] = {**result.metrics, "shift": result.shift}
        log(f"threshold {t:g} on {options.split}: {options.metric} {result.metrics[options.metric]:.4f}")
    chosen = choose_threshold(scores, options.metric)
    mod.cfg = dataclasses.replace(mod.cfg, threshold=chosen)
    return ThresholdSweep(options.split, options.metric, scores, chosen)
