"""The options of pragmatic inference (:class:`PragmaticConfig`) and the searches it knows."""

from __future__ import annotations

from dataclasses import dataclass

SEARCHES = ("state_factored", "beam")


@dataclass(frozen=True)
class PragmaticConfig:
    """Options of pragmatic inference (``pragmatic`` in ``fgr2r/conf/eval.yaml``)."""

    beam: int = 40  # routes kept per instruction: the search's width and the most candidates
    weight: float = 0.95  # lambda, the speaker's share in lambda S/sigma_S + (1 - lambda) F/sigma_F
    search: str = "state_factored"  # state_factored (official) | beam (plain; beam 1 = greedy)
    batch_size: int = 16  # instructions searched at once (the official 15)
    speaker_batch_size: int = 256  # routes the speaker scores at once
    physical_traversal: bool = False  # the trajectory is every expanded state, walked, then the chosen end

    def __post_init__(self):
        if isinstance(self.beam, bool) or not isinstance(self.beam, int) or self.beam < 1:
            raise ValueError(f"pragmatic.beam must be an integer >= 1, got {self.beam!r}")
        if not isinstance(self.weight, (int, float)) or not 0.0 <= float(self.weight) <= 1.0:
            raise ValueError(f"pragmatic.weight must be in [0, 1], got {self.weight!r}")
        if self.search not in SEARCHES:
            raise ValueError(f"pragmatic.search={self.search!r}; known: {', '.join(SEARCHES)}")
        for name in ("batch_size", "speaker_batch_size"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"pragmatic.{name} must be an integer >= 1, got {value!r}")
        if not isinstance(self.physical_traversal, bool):  # a ValueError, as every bad setting: one line, exit 2
            raise ValueError(  # noqa: TRY004
                f"pragmatic.physical_traversal must be true or false, got {self.physical_traversal!r}")

    @property
    def needs_speaker(self) -> bool:
        return self.weight > 0
