"""The lockstep protocol between a simulator and a policy, as a plain class with no transport.

sim_node drives it over rclpy; any other transport can drive the same class. The transport supplies a
clock, the callbacks below and the events (a reply came, a reset was asked for, time passed); the class
decides when a state is published, which reply steps the simulation, when an episode starts and when it
is given up.

The rules (docs/ros.md, "The lockstep protocol", has the sequence diagram):

1. Every published state waits for exactly one reply; that reply advances the simulation by one step and
   the next state is published. Any other reply is ignored (counted in ``ignored``).
2. Start-up: a pending episode starts only once ``ready()`` says the policy can hear it (the transport
   checks that the policy's subscription has matched, not only that a command publisher exists).
3. Reset handshake: a reset waits until the last published state has been answered (or ``reply_timeout``
   has passed), so that reply never becomes the first command of the next episode.
4. Retry: a state with no reply for ``reply_timeout`` is published again, and again every
   ``reply_timeout``, so a restarted or late policy gets it.
5. Abort: after ``abort_after`` seconds without a step the episode ends with ``Outcome.ABORTED``; so it does at
   once on ``interrupt`` (the transport saw the policy go away, e.g. deactivated: its stop command must not be
   taken for a reply).

Matching replies to states. With stamped replies (TwistStamped carrying the state's stamp) the transport
says whether a reply answers the current state, and the first such reply steps it; later ones (answers
to re-published copies) carry an old stamp and are ignored. Plain replies carry nothing: every copy of a
state the policy received is answered once, in order, so the class keeps the copies it published and not
yet saw answered in a FIFO (``owed``) and gives each reply to the oldest one. A reply that falls to a
copy of the current state steps it; one that falls to a copy of an older state is ignored (it is that
copy's late answer, or the answer to a later copy while older ones will never be answered).

A policy hears the copies published after its subscription matched, so the replies that come answer a
tail of the FIFO whose start is unknown. A reply given to a copy older than the one it answers is
harmless (same state: the step is right; older state: ignored); given to a newer copy, the answer to
state s would step state s + 1, and every later reply would lag one state behind. Copies are therefore
written off only on evidence that the ones in front will never be answered: a state timed out, an old
copy took a reply since the last publish, the current state still got none, and no reply came for
``reply_timeout / 2``. The whole FIFO is then cleared, which is exact as long as the policy answers each
copy within ``reply_timeout`` once it spins; a policy slower than that should use stamped replies. The
quiet half-timeout matters after a restart: the new policy answers the copies it heard before it began to
spin in one burst, and clearing in the middle of it would hand the rest of the burst to later states.
A plain reply the transport received before the oldest copy it could answer was published answers none
of them (``received_ns``, on ``wall_clock``): a policy's watchdog stop sent while the simulator was busy
resetting or stepping, or the late answer to a copy already written off. Without this it would fall to the
next copy and every later reply would lag one state behind; such replies are counted in ``early``.
A change of peers is not such evidence (the restarted policy may have heard copies sent just before the
simulator saw it): a restart costs one or two ``reply_timeout``s while the dead policy's copies in front
take the new one's first replies. At most ``MAX_OWED`` copies are kept, the oldest dropped first, so a
state that nobody answers does not grow the FIFO forever.
"""
from __future__ import annotations

import math
from collections import deque
from typing import Any, Callable

from snce_nav.sim.episode import Outcome


MAX_OWED = 1024  # plain replies: unanswered copies kept (about 8.5 min of re-publishes at 0.5 s)


class LockstepProtocol:
    """One simulator's side of the lockstep protocol.

    Callbacks (all called from the methods below, never from elsewhere):

    - ``start(phase, seed)``: reset the simulator to a new episode (the transport also announces it);
    - ``publish()``: send the simulator's current state (again, for a re-publish);
    - ``advance(action)``: step the simulator with ``action``; returns the step's Outcome (RUNNING while the
      episode goes on) or None when the step failed and the episode cannot go on;
    - ``end(outcome)``: the episode ended (after its final state went out; ABORTED without one);
    - ``ready()``: whether the policy is there to hear a first state;
    - ``warn(text)``: a warning for the log (the class throttles nothing itself; the transport may).

    ``clock()`` returns seconds on a monotonic clock. ``abort_after`` <= 0 never aborts.
    """

    def __init__(self, *, clock: Callable[[], float], start: Callable[[str, int], None], publish: Callable[[], None],
                 advance: Callable[[Any], Outcome | None], end: Callable[[Outcome], None],
                 ready: Callable[[], bool] = lambda: True,
                 warn: Callable[[str], None] = lambda text: None, reply_timeout: float = 0.5,
                 abort_after: float = 10.0, stamped: bool = False,
                 wall_clock: Callable[[], int] | None = None) -> None:
        if not (reply_timeout > 0 and math.isfinite(reply_timeout)):
            raise ValueError(f"parameter 'reply_timeout': must be a finite number > 0, got {reply_timeout!r}")
        if math.isnan(abort_after):
            raise ValueError("parameter 'abort_after': must be a number, got nan")
        self.clock, self._start, self._publish, self._advance, self._end = clock, start, publish, advance, end
        self._ready, self._warn = ready, warn
        self.reply_timeout = float(reply_timeout)
        self.abort_after = float(abort_after)
        self.stamped = bool(stamped)
        self.wall_clock = wall_clock  # ns on the clock of the transport's receive stamps (None: not compared)
        self.pending_reset: tuple[str, int] | None = None
        self.running = False  # an episode is in progress; its current state awaits a reply
        self.answered = True  # the current state got its reply (or none is due)
        self.serial = -1  # number of the current state
        # plain replies: (state number, wall_clock ns when it went out) of each copy published and not yet
        # answered, oldest first
        self.owed: deque[tuple[int, int | None]] = deque(maxlen=MAX_OWED)
        self.last_publish = -math.inf  # when the current state was last (re)published
        self.last_progress = -math.inf  # when the current state was first published
        self.old_reply_since_publish = False
        self.last_reply = -math.inf  # when the last reply of any kind came
        # figures
        self.steps = 0
        self.ignored = 0  # replies that stepped nothing
        self.early = 0  # of them: received before any copy they could answer was published
        self.republished = 0
        self.written_off = 0  # copies whose replies were given up on
        self.aborted = 0

    # ------------------------------------------------------------------------------ events
    def request_reset(self, phase: str, seed: int) -> None:
        """Start an episode of ``phase`` with ``seed`` as soon as the rules allow (a later request replaces it)."""
        self.pending_reset = (phase, int(seed))
        self.poll()

    def cancel_reset(self) -> None:
        self.pending_reset = None

    def on_reply(self, action: Any, matches: bool | None = None, received_ns: int | None = None) -> bool:
        """A command came. ``matches``: for stamped replies, whether it carries the current state's stamp;
        ``received_ns``: when the transport received it, on ``wall_clock`` (None or 0: unknown).

        Returns whether it stepped the simulation.
        """
        self.last_reply = self.clock()
        if self.stamped:
            if not matches or self.answered:
                self.ignored += 1
                return False
            self.owed.clear()
        else:
            if not self.owed:
                self.ignored += 1  # nobody asked for it
                return False
            published_ns = self.owed[0][1]
            if received_ns and published_ns is not None and received_ns < published_ns:
                self.ignored += 1  # sent before the copy went out: it answers none of those owed
                self.early += 1
                return False
            serial, _ = self.owed.popleft()
            if serial != self.serial or self.answered:
                self.ignored += 1  # the late answer to an older copy
                self.old_reply_since_publish = True
                return False
        self.answered = True
        if self.pending_reset is not None or not self.running:
            self.poll()  # the reply to the last state of an episode: a reset may go ahead
            return False
        self.steps += 1
        outcome = self._advance(action)
        if outcome is None:  # the step failed; the transport reported it
            self.running = False
            self.poll()
            return True
        self._new_state()
        if outcome.final:
            self.running = False
            self._end(outcome)
        return True

    def interrupt(self, reason: str) -> bool:
        """End the running episode ABORTED now (the policy walked away, e.g. it was deactivated): no later reply
        steps it. Whether an episode was running."""
        if not self.running:
            return False
        self.running = False
        self.answered = True
        self.owed.clear()  # the policy that went away answers none of them (its stop command: no one asked)
        self.aborted += 1
        self._warn(f"{reason}: episode aborted")
        self._end(Outcome.ABORTED)
        return True

    def poll(self) -> None:
        """Let time pass: start a pending reset, re-publish an unanswered state, abort a dead episode."""
        now = self.clock()
        if self.pending_reset is not None:
            if not self._ready():
                return
            if not self.answered:
                if now - self.last_publish < self.reply_timeout:
                    return
                self._write_off(now)
            phase, seed = self.pending_reset
            self.pending_reset = None
            self.running = True
            self._start(phase, seed)
            self._new_state()
            return
        if not self.running or self.answered:
            return
        if self.abort_after > 0 and now - self.last_progress >= self.abort_after:
            self.running = False
            self.answered = True
            self.aborted += 1
            self._warn(f"no reply for {now - self.last_progress:.1f}s (abort_after {self.abort_after:g}s): "
                       "episode aborted")
            self._end(Outcome.ABORTED)
            return
        if now - self.last_publish >= self.reply_timeout:
            self._write_off(now)
            self.republished += 1
            self._warn(f"no reply for {now - self.last_progress:.1f}s: state published again "
                       f"(reply_timeout {self.reply_timeout:g}s)")
            self._send(now)

    # ------------------------------------------------------------------------------ internals
    def _new_state(self) -> None:
        now = self.clock()
        self.serial += 1
        self.answered = False
        self.last_progress = now
        self._send(now)

    def _send(self, now: float) -> None:
        self.last_publish = now
        self.old_reply_since_publish = False
        if not self.stamped:
            self.owed.append((self.serial, None if self.wall_clock is None else self.wall_clock()))
        self._publish()

    def _write_off(self, now: float) -> None:
        """A state timed out: give up on copies whose answers cannot come (see the module's docstring)."""
        if not self.owed:
            return
        if self.old_reply_since_publish and now - self.last_reply >= self.reply_timeout / 2:
            self.written_off += len(self.owed)
            self.owed.clear()
        self.old_reply_since_publish = False

    def figures(self) -> dict:
        return {"steps": self.steps, "ignored_replies": self.ignored, "republished": self.republished,
                "written_off": self.written_off, "aborted": self.aborted, "early_replies": self.early}
