"""A plan-and-explore run recorded or streamed as it happens (``dashkb explore --record``,
``--live``).

:class:`LoopTap` is an observer of :class:`~dashkb.planning.explore.ExploreLoop` (its
``observers``): at the loop's first event it attaches a :class:`~dashkb.abox.recording.MappingTap`
to the loop's mapping loop, so that every processed scan sends the robot pose and transforms and
the large messages (maps, markers, trajectory) go at most once per ``period_s`` of the run's
clock and within a share ``budget`` of the loop's wall time; every loop event goes on its topic (plans on ``/dashkb/plans`` with the plan's markers on
``/dashkb/plan``, questions on ``/dashkb/questions``, the rest on ``/dashkb/decisions``) and the
``end`` event sends the last full snapshot. The topics are :data:`dashkb.abox.recording.TOPICS`.
The sink is a :class:`~dashkb.abox.recording.Recorder` (an MCAP file) or a
:class:`~dashkb.planning.live.LiveServer` (Foxglove's WebSocket protocol), or several.
"""

from __future__ import annotations

from collections.abc import Iterable

from dashkb.abox.recording import MappingTap, Recorder

__all__ = ["LoopTap", "Fanout"]


class Fanout:
    """Several sinks as one: every message goes to each, in order."""

    def __init__(self, sinks: Iterable):
        self.sinks = list(sinks)

    def write(self, topic: str, msg, stamp_s: float) -> None:
        for s in self.sinks:
            s.write(topic, msg, stamp_s)

    def close(self) -> None:
        for s in self.sinks:
            s.close()


class LoopTap:
    """Sends a running explore loop's knowledge and events to a sink (see the module docstring).

    Args:
        sink: a :class:`~dashkb.abox.recording.Recorder`, a
            :class:`~dashkb.planning.live.LiveServer`, a :class:`Fanout` of them, or anything
            with ``write(topic, message, stamp_s)``.
        period_s, budget: see :class:`~dashkb.abox.recording.MappingTap`.
    """

    def __init__(self, sink, *, period_s: float = 1.0, budget: float = 0.05):
        self.sink = sink
        self.tap = MappingTap(sink, period_s=period_s, budget=budget)
        self._attached = None

    def __call__(self, ev: dict, loop) -> None:
        if self._attached is not loop.mapper:
            loop.mapper.observers.append(self.tap)
            self._attached = loop.mapper
        self.tap.event(ev, loop.kb)

    @classmethod
    def to_file(cls, path, *, period_s: float = 1.0, budget: float = 0.05, overwrite: bool = True) -> LoopTap:
        """A tap that records to an MCAP bag at ``path`` (close it with :meth:`close`)."""
        return cls(Recorder(path, overwrite=overwrite), period_s=period_s, budget=budget)

    def close(self) -> None:
        close = getattr(self.sink, "close", None)
        if close is not None:
            close()
