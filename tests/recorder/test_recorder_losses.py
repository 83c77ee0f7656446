"""recorder.losses.LossTracker: received counts against the senders' settled health (pure)."""

from __future__ import annotations

from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.recorder.losses import LossTracker, gap_event

H = "h0"
ROTOR = keys.rotor(H)


def health(service: str, k: int, sent: dict[str, int]) -> m.Health:
    zeros = dict.fromkeys(
        ("loop_hz", "period_p50_us", "period_p99_us", "period_max_us", "input_age_p50_us"),
        0.0,
    )
    zeros |= dict.fromkeys(("input_age_p99_us", "input_age_max_us", "cpu_s", "cpu_pct"), 0.0)
    counts = dict.fromkeys(("deadline_misses", "rejected", "queue_drops", "rejected_stale"), 0)
    return m.Health(
        tick=k,
        t_ns=k * 1_000_000,
        service=service,
        state="running",
        sent=sent,
        wall_ns=0,
        **zeros,
        **counts,
    )


def feed(tr: LossTracker, received: list[int], every: int = 250, service: str = "physics"):
    """Physics publishes one rotor state per tick; ``received[i]``: how many of the ticks
    before health i reached the recorder (cumulative); its health every ``every`` ticks.
    Returns the gaps, with the finish's."""
    gaps = []
    for i, got in enumerate(received):
        while tr.received.get(ROTOR, 0) < got:
            tr.receive(ROTOR)
        k = (i + 1) * every
        gaps += tr.health(health(service, k, {"rotor": k, "recorded": 7}), k / 1000)
    return gaps + tr.finish()


def test_nothing_lost_reports_nothing_and_a_counter_is_no_stream():
    tr = LossTracker(H, "recorder", exact_start=True)
    assert feed(tr, [250, 500, 750, 1000]) == []
    assert tr.lost == 0


def test_a_loss_is_one_gap_with_its_count_and_time_range():
    tr = LossTracker(H, "recorder", exact_start=True)
    gaps = feed(tr, [250, 300, 300, 550, 800, 1050])  # 200 + 250 lost in two windows
    assert len(gaps) == 1
    gap, tick, t_ns = gaps[0]
    assert (gap.key, gap.lost, gap.from_s, gap.to_s) == (ROTOR, 450, 0.25, 0.75)
    assert (gap.sent, gap.received) == (750, 300) and (tick, t_ns) == (750, 750_000_000)
    assert tr.lost == 450
    ev = gap_event(gap, "recorder", tick, t_ns)
    assert ev.kind == m.EventKind.GAP and ev.source == "recorder"
    assert ev.detail == (
        "rotor: 450 messages lost between 0.250 and 0.750 s (300 of 750 sent reached the recorder)"
    )
    assert m.Event.decode(ev.encode()) == ev


def test_two_losses_are_two_gaps_and_the_end_closes_an_open_one():
    tr = LossTracker(H, "recorder", exact_start=True)
    gaps = [g for g, _, _ in feed(tr, [250, 400, 650, 900, 1000])]
    assert [(g.lost, g.from_s, g.to_s) for g in gaps] == [(100, 0.25, 0.5), (150, 1.0, 1.25)]


def test_lockstep_counts_from_the_first_message_realtime_from_the_first_settled_health():
    lock = LossTracker(H, "recorder", exact_start=True)
    assert [g.lost for g, _, _ in feed(lock, [200, 450, 700])] == [50]
    real = LossTracker(H, "recorder", exact_start=False)  # 50 sent before it subscribed
    assert feed(real, [200, 450, 700]) == []


def test_several_senders_of_one_key_and_the_recorders_own_health():
    tr = LossTracker(H, "recorder", exact_start=True)
    for _ in range(15):
        tr.receive(keys.event(H, "physics"))
    gaps = []
    for i in range(4):
        gaps += tr.health(health("recorder", i, {"event/physics": 99}), i)  # its own: ignored
    gaps += tr.health(health("physics", 1, {"event/physics": 10}), 1)
    gaps += tr.health(health("helper", 1, {"event/physics": 6}), 1)
    gaps += tr.finish()
    assert [(g.lost, g.sent, g.received) for g, _, _ in gaps] == [(1, 16, 15)]
