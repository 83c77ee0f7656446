"""A joint-space PD controller in place of the coordinator (press). The task's x_d lies 1 cm
inside the scale, out of reach: theta_d is linearised about the contact point x_c 1 cm above
it (theta_c + J^-1 (x_d - x_c)) with K_theta = J^T K J there, so the tip pushes K (x_d - x_c)
on the scale; gravity compensated; the other fingers hold their first pose. Like the
coordinator it sees the hand only through encoder counts and currents."""

import numpy as np

from qddhand.api import Node, messages
from qddhand.hand_model.encoder import angle_from_counts
from qddhand.hand_model.gravity import gravity_torque_nm
from qddhand.hand_model.kinematics import FingerKinematics
from qddhand.hand_model.transmission import Differential

Command = messages.TorqueCommand


class PDController(Node):
    def __init__(self, ctx):
        every = ctx.scenario.impedance_every  # 200 Hz at the 1 ms tick, like the coordinator
        self.period_ticks = every
        self.inputs = (ctx.input("enc", "finger/*/encoder", messages.EncoderReading, every=every),)
        self.cmd = {f: ctx.publisher(f"finger/{f}/command", Command) for f in ctx.fingers}
        self.hand, task = ctx.params, ctx.scenario.task
        self.diff = Differential.from_params(self.hand)
        self.kin = [FingerKinematics.from_params(f) for f in self.hand.fingers]
        self.pressing = int(task.get("finger", 0))
        kin, x_d = self.kin[self.pressing], np.asarray(task["x_d_m"])
        theta_c = kin.ik(x_d + np.array([0.0, 0.01]))
        j = kin.jacobian(theta_c)
        self.goal = {self.pressing: theta_c + np.linalg.solve(j, [0.0, -0.01])}
        self.k = j.T @ np.diag(task["k_n_m"]) @ j  # N*m/rad: the task's stiffness at x_d
        self.b = j.T @ np.diag(task["b_ns_m"]) @ j
        self.hold_k, self.hold_b = np.diag([0.3, 0.3]), np.diag([0.01, 0.01])  # N*m/rad, N*m*s/rad
        self.limit = self.hand.motor.torque_limit_nm
        self.armed = False

    def step(self, tick):
        for e in tick.latest["enc"]:
            if e is None:
                return "running"  # realtime: not every finger has reported yet
        for f, e in enumerate(tick.latest["enc"]):
            q = [angle_from_counts(c, self.hand.encoder_cpr) for c in e.counts]
            theta = self.diff.joint_from_motor(q)
            theta_dot = self.diff.joint_from_motor(e.velocity_rad_s)
            goal = self.goal.setdefault(f, theta)  # the others hold their first pose
            k, b = (self.k, self.b) if f == self.pressing else (self.hold_k, self.hold_b)
            tau_theta = k @ (goal - theta) - b @ theta_dot
            tau_theta = tau_theta + gravity_torque_nm(self.hand.fingers[f], theta)
            tau = np.clip(
                self.diff.motor_torque_from_joint_torque(tau_theta), -self.limit, self.limit
            )
            cmd = Command(
                tick=tick.k, t_ns=tick.t_ns, finger=f, torque_nm=tuple(tau), arm=not self.armed
            )
            self.cmd[f].put(cmd)
        self.armed = True
        return "running"
