"""Which of a node's configured inputs have been heard from (pure: no ROS).

A node started one per process (``ros2 run``) depends on topics of other
processes; until the first message of each has arrived it cannot do its
job, and a topic that is never heard from (a node not started, a wrong
namespace, a QoS that does not match) looks the same as a slow start
unless someone says which. :class:`InputWatch` counts each input's
messages and keeps when the first came; the nodes put
:meth:`InputWatch.key_values` (with the matched publishers each
subscription has) into their diagnostics and name :attr:`InputWatch.never_heard`
in the status message.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

from exo_core.topics import NEVER_HEARD_KEY

__all__ = ["NEVER_HEARD_KEY", "InputWatch", "never_heard_of"]


class InputWatch:
    """Message counts of a node's configured inputs (topic names as the node gives them).

    :param inputs: the inputs in force (each counts from zero); more may be
        counted (:meth:`heard` of a name not configured), which only
        :meth:`configure` makes count toward :attr:`never_heard`.
    """

    def __init__(self, inputs: Iterable[str] = ()) -> None:
        self.counts: dict[str, int] = {}
        self.first: dict[str, float] = {}  # [s] of the first message, the caller's clock
        self.inputs: tuple[str, ...] = ()
        self.configure(inputs)

    def configure(self, inputs: Iterable[str]) -> None:
        """The inputs in force from now on (counts of the known ones are kept)."""
        self.inputs = tuple(dict.fromkeys(inputs))
        for name in self.inputs:
            self.counts.setdefault(name, 0)

    def heard(self, name: str, now: float) -> bool:
        """One message of ``name`` arrived at ``now`` [s].

        :returns: whether it was the last configured input's first message (every input
            heard from now on): the node reports that at once, not a period later.
        """
        count = self.counts.get(name, 0)
        self.counts[name] = count + 1
        if count:
            return False
        self.first[name] = now
        return name in self.inputs and self.all_heard

    @property
    def never_heard(self) -> tuple[str, ...]:
        """The configured inputs without a single message so far, in their order."""
        return tuple(name for name in self.inputs if not self.counts.get(name))

    @property
    def all_heard(self) -> bool:
        return not self.never_heard

    def describe(self) -> str:
        """``""`` when every input was heard, else ``never heard from: a, b``."""
        missing = self.never_heard
        return f"never heard from: {', '.join(missing)}" if missing else ""

    def key_values(self, publishers: Mapping[str, int] | None = None,
                   since: float | None = None) -> list[tuple[str, str]]:
        """Diagnostics key-values: :data:`NEVER_HEARD_KEY`, then per configured input
        ``input/<name>/received`` (messages so far), ``input/<name>/publishers``
        (matched publishers, if given) and ``input/<name>/first_after`` ([s] from
        ``since`` to its first message, if given and heard).
        """
        out = [(NEVER_HEARD_KEY, ", ".join(self.never_heard))]
        for name in self.inputs:
            out.append((f"input/{name}/received", str(self.counts.get(name, 0))))
            if publishers is not None and name in publishers:
                out.append((f"input/{name}/publishers", str(publishers[name])))
            if since is not None and name in self.first:
                out.append((f"input/{name}/first_after", f"{self.first[name] - since:.3f}"))
        return out


def never_heard_of(values: Mapping[str, str]) -> tuple[str, ...] | None:
    """The inputs a diagnostics status's key-values (``{key: value}``) name as never heard,
    or None when the status has no :data:`NEVER_HEARD_KEY`."""
    if NEVER_HEARD_KEY not in values:
        return None
    text = values[NEVER_HEARD_KEY].strip()
    return tuple(n.strip() for n in text.split(",")) if text else ()
