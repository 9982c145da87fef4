"""Where a run's radio messages went: heard, lost to the configured network model, or lost to
overload (the machine: the relay expiring them, Zenoh queues and socket buffers dropping them,
arrival after the receiver's window closed).

The world counts the messages it expected (one per (receiver, sender) pair in range, per tick)
and those heard in their window; the relay counts what its loss model dropped. Whatever was
expected and neither heard nor dropped by the model was lost to overload, so a fault experiment
can tell the loss it configured from the loss the CPUs added. An uplink drop (``uplink_loss``)
loses a message for all its receivers: it is counted as many times as a message has receivers
on average (expected messages over messages the relay saw leave their senders).
"""

from __future__ import annotations

OVERLOAD_WARN_FRACTION = 0.02  # a run whose overload losses pass this share of the expected is flagged


def radio_losses(heard: int, expected: int, relay: dict | None) -> dict | None:
    """``heard``/``expected``: the world's counts; ``relay``: the relay's totals
    (``down_dropped``, ``up_dropped``, ``up_sent``, ``expired``, ``stale``; None when it wrote
    none). -> ``{expected, heard, dropped_configured, dropped_overload, overload_fraction,
    configured_fraction, relay_expired}``, or None when nothing was expected or the relay's
    counts are missing."""
    if expected <= 0 or relay is None:
        return None
    up_sent = int(relay.get("up_sent") or 0)
    fanout = expected / up_sent if up_sent > 0 else 0.0
    configured = int(relay.get("down_dropped") or 0) + round(int(relay.get("up_dropped") or 0) * fanout)
    configured = min(configured, expected - min(heard, expected))
    overload = max(expected - heard - configured, 0)
    return {"expected": expected, "heard": heard, "dropped_configured": configured,
            "dropped_overload": overload, "configured_fraction": configured / expected,
            "overload_fraction": overload / expected,
            "relay_expired": int(relay.get("expired") or 0) + int(relay.get("stale") or 0)}


def overloaded(losses: dict | None, threshold: float = OVERLOAD_WARN_FRACTION) -> bool:
    """Whether more of the expected messages were lost to overload than ``threshold``."""
    return losses is not None and losses["overload_fraction"] > threshold


def describe(losses: dict | None) -> str | None:
    """One line for the launcher's table, or None without counts."""
    if losses is None:
        return None
    line = (f"radio: {losses['heard']}/{losses['expected']} messages heard; lost to the configured model "
            f"{losses['dropped_configured']} ({100 * losses['configured_fraction']:.1f}%), to overload "
            f"{losses['dropped_overload']} ({100 * losses['overload_fraction']:.1f}%; "
            f"{losses['relay_expired']} expired at the relay)")
    if overloaded(losses):
        line += ": the machine, not the network model, lost these (too little CPU for the radio plane)"
    return line
