"""A slip detector at 100 Hz: a finger whose motors turn while they push is sliding."""

from qddhand.api import FINGER, T_NS, TICK, Bool, Float, Node, field, message, messages


@message("slip_estimate", version=1)
class SlipEstimate:
    """Per finger: how fast its motors turn while loaded (a slide), from the encoders."""

    tick: int = field(TICK)
    t_ns: int = field(T_NS)
    finger: int = field(FINGER, "finger index")
    speed_rad_s: float = field(Float(1e9), "mean |velocity| of the finger's two motors")
    load_a: float = field(Float(1e9), "mean |i_q| of the finger's two motors")
    slipping: bool = field(Bool(), "turning faster than speed_rad_s while above load_a")


class SlipDetector(Node):
    period_ticks = 10  # every 10th 1 ms tick: 100 Hz

    def __init__(self, ctx):
        self.inputs = (ctx.input("enc", "finger/*/encoder", messages.EncoderReading, every=10),)
        self.out = ctx.publisher("slip/estimate", SlipEstimate)
        self.speed = ctx.param("speed_rad_s", 2.0)
        self.load = ctx.param("load_a", 0.2)

    def step(self, tick):
        for e in tick.fresh.get("enc", ()):
            speed = (abs(e.velocity_rad_s[0]) + abs(e.velocity_rad_s[1])) / 2
            load = (abs(e.i_q_a[0]) + abs(e.i_q_a[1])) / 2
            slip = speed > self.speed and load > self.load
            m = SlipEstimate(tick.k, tick.t_ns, e.finger, speed, load, slip)
            self.out.put(m)
        return "running"
