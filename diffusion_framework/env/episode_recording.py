"""The episode being recorded: its metadata, the sinks its ticks go to, and what happened in it, counted."""
from __future__ import annotations

from dataclasses import dataclass, field, fields

from diffusion_framework.env.action_queue import ActionCounts
from diffusion_framework.env.tick_sinks import Tick, TickSink


@dataclass
class EpisodeStats:
    """What happened in the episode in flight, counted (every field a count: `add` sums them all); the
    saved episode's metadata stores them (`as_meta`)."""

    counts: ActionCounts = field(default_factory=ActionCounts)
    late_frames: int = 0  # a camera's newest frame was older than one control period at a tick
    repeated_frames: int = 0  # a camera delivered no new frame since the previous tick
    missed_ticks: int = 0  # control ticks the loop was too late for (wall clock)
    ticks: int = 0

    def add(self, other: EpisodeStats) -> None:
        """Add every count of `other` to these."""
        for f in fields(self):
            mine = getattr(self, f.name)
            if isinstance(mine, ActionCounts):
                mine.add(getattr(other, f.name))
            else:
                setattr(self, f.name, mine + getattr(other, f.name))

    def as_dict(self) -> dict[str, int]:
        """Every count by name, the action counts' flattened in."""
        out: dict[str, int] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            out.update(value.as_dict() if isinstance(value, ActionCounts) else {f.name: value})
        return out

    def as_meta(self, seconds: float) -> dict:
        """The episode metadata's stats (their stored keys), after `seconds` of recording on the env's clock."""
        return {"action_counts": self.counts.as_dict(), "late_frames": self.late_frames,
                "repeated_frames": self.repeated_frames, "missed_ticks": self.missed_ticks,
                "control_rate_hz": self.ticks / max(seconds, 1e-9)}


@dataclass
class Recording:
    """The episode being recorded: its metadata, its sinks, when it started (env clock), how many ticks they got."""

    meta: dict
    sinks: list[TickSink]
    started: float
    ticks: int = 0
    last_time: float = float("-inf")

    def add(self, tick: Tick) -> None:
        """Give `tick` to every sink; a tick at the instant of the last one replaces it (tick_sinks.py)."""
        replaces_last = tick.timestamp <= self.last_time
        for sink in self.sinks:
            sink.add(tick, replaces_last)
        if not replaces_last:
            self.ticks += 1
            self.last_time = tick.timestamp

    def close(self, end_meta: dict | None) -> list:
        """Close every sink: kept (with the episode's metadata and `end_meta`), or discarded (None). The
        first error is raised once all are closed."""
        meta = None if end_meta is None else {**self.meta, **end_meta}
        results, errors = [], []
        for sink in self.sinks:
            try:
                results.append(sink.close(meta))
            except Exception as exc:  # noqa: BLE001 - the other sinks still close
                results.append(None)
                errors.append(exc)
        if errors:
            raise errors[0]
        return results
