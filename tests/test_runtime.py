"""The receding-horizon runtime with scripted policies: at most 8 actions per chunk,
time-aligned chunks, early requests by the inference latency, the standby chunk on an
instruction switch, the safety clamp, faults (raise, NaN) handing control back, and an
inference slower than the control period never stalling the loop."""

import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest

from endolift.errors import PolicyError
from endolift.runtime.inference import PlanRequest, ProcessInference
from endolift.policy import SHIPPED
from endolift.policy.interface import PolicyInputs
from endolift.runtime.policy_runtime import LOCKSTEP, THREAD, PolicyRuntime, RuntimeConfig
from teleop.control_loop import ControlLoop
from teleop.devices.base import ControlContext
from teleop.devices.config import ScriptConfig
from teleop.devices.script import ScriptedDevice
from teleop.sessions.events import ControlEvent, LogKind, Source
from teleop.instructions import CANONICAL, FORWARD_NAVIGATION, URGENT_RETRACTION, mode_of
from twin.mode import Mode


class ScriptedPolicy:
    """Chunks that say where they came from: a_fwd -30 (forward) or +30 (retraction),
    a_ud = index in the chunk, a_lr = number of the plan."""

    inputs = PolicyInputs()

    def __init__(self, retract_fwd=30.0, fail_on=None, gate=None):
        self.plans, self.retract_fwd, self.fail_on, self.gate = 0, retract_fwd, fail_on, gate
        self.seen_instructions: list[str] = []

    def predict(self, rgb, instructions, prev_action, seed=0, proprio=None, route=None):
        if self.gate is not None and self.plans >= 1:
            self.gate.wait(timeout=30)
        self.plans += 1
        if self.fail_on == self.plans:
            raise RuntimeError("scripted failure")
        self.seen_instructions += list(instructions)
        out = np.zeros((len(instructions), 32, 3))
        for b, text in enumerate(instructions):
            out[b, :, 0] = self.retract_fwd if mode_of(text) == Mode.RETRACT else -30.0
            out[b, :, 1] = np.arange(32)
            out[b, :, 2] = self.plans
        if self.fail_on == -self.plans:
            out[0, 3, 1] = np.nan
        return SimpleNamespace(motor=out)


def _ctx(step, instruction=FORWARD_NAVIGATION, frame_age=0):
    obs = SimpleNamespace(step=step, rgb=np.zeros((8, 8, 3), np.uint8), action=np.zeros(3), bend_deg=np.zeros(2),
                          frame_latency_steps=frame_age)
    return ControlContext(obs, mode_of(instruction), instruction)


def _drive(runtime, steps, instruction_at=lambda s: FORWARD_NAVIGATION):
    outs = []
    for s in range(steps):
        outs.append(runtime.get_action(_ctx(s, instruction_at(s))))
    return outs


def _runtime(policy, **kw):
    rt = PolicyRuntime(policy, RuntimeConfig(inference=LOCKSTEP, torch_threads=None, **kw))
    rt.connect()
    rt.start_episode(None)
    return rt


def test_each_chunk_runs_at_most_8_actions_aligned_to_its_frame():
    for delay in (0, 3):
        rt = _runtime(ScriptedPolicy(), lockstep_delay_steps=delay)
        a = np.array([o.action for o in _drive(rt, 60)])
        plan = a[delay:, 2]
        runs = np.diff(np.flatnonzero(np.diff(np.concatenate([[-1], plan, [-1]])) != 0))
        assert runs[1:-1].tolist() == [8] * (len(runs) - 2)     # every plan in the middle ran exactly 8 steps
        # a plan from the frame of step f supplies step s with index s - f; with a 3-step
        # inference it was asked for 3 steps early, so it lands when the 8 are done
        first = int(np.flatnonzero(plan == 2)[0]) + delay
        assert a[first, 1] == delay
        assert np.all(a[:delay] == 0)                             # nothing to execute before the first plan
        rt.disconnect()


def test_a_pipelined_frame_aligns_the_chunk_to_the_step_it_shows():
    """A frame one step old (the pipelined twin) shows the pose of step s - 1: its plan is
    that step's, so it lands 2 steps after it, one step sooner, and supplies index s - f."""
    for age in (0, 1):
        rt = _runtime(ScriptedPolicy(), lockstep_delay_steps=2)
        first = 2 - age                                            # steps after step 10
        a = np.array([rt.get_action(_ctx(s, frame_age=age)).action for s in range(10, 11 + first)])
        assert np.all(a[:first] == 0) and a[first, 2] == 1 and a[first, 1] == 2
        assert rt.active.frame_step == 10 - age
        rt.disconnect()


def test_a_late_plan_keeps_the_chunk_running_then_holds():
    rt = _runtime(ScriptedPolicy(), lockstep_delay_steps=12, execute_steps=8)
    a = np.array([o.action for o in _drive(rt, 60)])
    # lead is capped at 7, so plans are asked 1 step after activation and land 12 steps
    # after their frame: indices beyond 8 run while waiting, the scope never stops
    assert a[12:, 1].max() > 8 and np.all(a[12:, 0] == -30.0)
    rt.disconnect()
    # 20 steps per plan: each chunk runs from index 20 to its end, then the scope holds
    rt = _runtime(ScriptedPolicy(), lockstep_delay_steps=20)
    outs = _drive(rt, 50)
    a = np.array([o.action for o in outs])
    assert a[20, 1] == 20 and a[31, 1] == 31 and np.all(a[32:41] == 0.0) and a[41, 1] == 20
    notes = [d["message"] for o in outs for k, d in o.log if k == LogKind.NOTE]
    assert sum("holding still" in m for m in notes) == 2      # before the first plan, and after the chunk
    rt.disconnect()


def test_switch_takes_the_standby_chunk_at_once_and_replans():
    pol = ScriptedPolicy()
    rt = _runtime(pol, lockstep_delay_steps=3)
    outs = _drive(rt, 40, lambda s: FORWARD_NAVIGATION if s < 30 else URGENT_RETRACTION)
    a = np.array([o.action for o in outs])
    assert np.all(a[3:30, 0] == -30.0)
    assert a[30, 0] == 30.0                                   # the very step of the switch retracts
    assert a[30, 2] < a[33, 2]                                # ... and a fresh plan took over 3 steps later
    note = [d for k, d in outs[30].log if k == LogKind.NOTE][0]
    assert "standby chunk" in note["message"]
    # both anchors, always: only canonical instruction text reaches the policy
    assert set(pol.seen_instructions) == set(CANONICAL)
    rt.disconnect()


def test_no_standby_means_holding_until_the_replan():
    rt = _runtime(ScriptedPolicy(), lockstep_delay_steps=3, standby=False)
    a = np.array([o.action for o in _drive(rt, 40, lambda s: FORWARD_NAVIGATION if s < 30 else URGENT_RETRACTION)])
    assert np.all(a[30:33] == 0.0) and a[33, 0] == 30.0
    rt.disconnect()


def test_safety_clamp_blocks_advance_under_urgent_retraction_and_logs_it():
    rt = _runtime(ScriptedPolicy(retract_fwd=-20.0), lockstep_delay_steps=0)
    outs = _drive(rt, 10, lambda s: URGENT_RETRACTION)
    assert all(o.action[0] == 0.0 for o in outs)
    iv = [d for o in outs for k, d in o.log if k == LogKind.INTERVENTION]
    assert len(iv) == 10 and iv[0]["requested"][0] == -20.0 and iv[0]["sent"][0] == 0.0
    assert rt.stats["interventions"] == 10
    rt.disconnect()
    # motor limits
    rt = _runtime(ScriptedPolicy(), lockstep_delay_steps=0, motor_limits=(10.0, 150.0, 150.0))
    out = rt.get_action(_ctx(0))
    assert out.action[0] == -10.0 and out.log[-1][1]["message"] == "motor limit"
    rt.disconnect()


@pytest.mark.parametrize("fail_on, message", [(2, "raised RuntimeError: scripted failure"), (-2, "non-finite")])
def test_a_failing_policy_holds_still_logs_and_releases_control(fail_on, message):
    rt = _runtime(ScriptedPolicy(fail_on=fail_on), lockstep_delay_steps=0)
    outs = _drive(rt, 12)
    k = next(i for i, o in enumerate(outs) if ControlEvent.RELEASE in o.events)
    assert k == 8 and np.all(outs[k].action == 0.0)
    (kind, data), = [e for e in outs[k].log if e[0] == LogKind.FAULT]
    assert message in data["message"] and "control back to the operator" in data["message"]
    rt.disconnect()


def test_threaded_inference_never_stalls_the_loop():
    gate = threading.Event()
    rt = PolicyRuntime(ScriptedPolicy(gate=gate), RuntimeConfig(inference=THREAD, torch_threads=None))
    rt.connect()
    rt.start_episode(None)
    first = rt.get_action(_ctx(0))
    deadline = time.monotonic() + 10
    while rt.stats["plans"] == 0 and time.monotonic() < deadline:      # the first plan lands
        time.sleep(0.01)
        first = rt.get_action(_ctx(1))
    # the second plan blocks in the policy: the loop goes on stepping through the chunk
    acts = [rt.get_action(_ctx(s)).action for s in range(2, 30)]
    assert all(a[0] == -30.0 for a in acts) and acts[-1][1] == 29.0 and first.action[2] == 1.0
    gate.set()
    deadline = time.monotonic() + 10
    while rt.stats["plans"] < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
        rt.get_action(_ctx(30))
    assert rt.stats["plans"] == 2
    rt.disconnect()


def test_trigger_during_hand_off_never_advances(colon_twin):
    """Hand-off and alarm in the same step: the policy starts under urgent retraction."""
    events = ({"t": 0.0, "key": "w", "down": True}, {"t": 0.5, "key": "w", "down": False},
              {"t": 0.5, "key": "p"}, {"t": 0.5, "key": "m"})
    operator = ScriptedDevice(ScriptConfig(events=events))
    rt = PolicyRuntime(ScriptedPolicy(), RuntimeConfig(inference=LOCKSTEP, lockstep_delay_steps=2, torch_threads=None))
    with rt:
        loop = ControlLoop(colon_twin, operator, autopilot=rt)
        loop.start_episode(0)
        infos = [loop.step() for _ in range(30)]
    policy_steps = [i for i, inf in enumerate(infos) if inf.source == Source.POLICY]
    assert policy_steps[0] == 10 and loop.mode == Mode.RETRACT
    assert all(infos[i].obs.action[0] >= 0 for i in policy_steps)
    assert max(infos[i].obs.action[0] for i in policy_steps) > 0


def test_process_inference_plans_with_the_shipped_policy():
    inf = ProcessInference(str(SHIPPED))
    try:
        rgb = np.random.default_rng(0).integers(0, 255, (480, 480, 3), dtype=np.uint8)
        inf.submit(PlanRequest(0, rgb, CANONICAL, np.zeros(3), 0, proprio=np.zeros(6), route=np.array([0.0, 0.0, 1.0])))
        deadline = time.monotonic() + 60
        while (res := inf.poll()) is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert res.error is None and res.chunks.shape == (2, 32, 3) and np.all(np.isfinite(res.chunks))
        assert np.all(np.abs(res.chunks) <= np.array([60, 150, 150]) + 1e-9)
        inf._proc.kill()                       # the planner dies: the next plan is a fault, not a traceback
        inf._proc.join(timeout=10)
        inf.submit(PlanRequest(1, rgb, CANONICAL, np.zeros(3), 1, proprio=np.zeros(6)))
        deadline = time.monotonic() + 30
        while (res := inf.poll()) is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert res.chunks is None and "inference process died" in res.error and not inf.busy
    finally:
        inf.close()
    with pytest.raises(PolicyError, match="could not load"):
        ProcessInference("/nonexistent/policy", start_timeout_s=120)


def test_the_clamp_holds_the_bend_at_its_limit_and_logs_it():
    rt = _runtime(ScriptedPolicy(), lockstep_delay_steps=0, max_bend_deg=110.0)
    ctx = _ctx(0)
    ctx.obs.bend_deg = np.array([100.0, 60.0])               # 116.6 deg, beyond the limit
    out = rt.get_action(ctx)                                 # the scripted chunk bends up and right
    radial = np.array([100.0, 60.0]) / np.hypot(100.0, 60.0)
    assert abs(out.action[1:] @ radial) < 1e-9               # nothing further out ...
    assert out.action[0] == -30.0                            # ... the axial command untouched
    iv = [d for k, d in out.log if k == LogKind.INTERVENTION]
    assert iv and iv[-1]["message"] == "bend held at its limit"
    ctx = _ctx(1)
    ctx.obs.bend_deg = np.array([60.0, 40.0])                # within it: nothing changes
    assert not [d for k, d in rt.get_action(ctx).log if k == LogKind.INTERVENTION]
    rt.disconnect()


def test_an_asynchronous_request_goes_out_after_the_action():
    """With a chunk running, the next plan's request waits for `after_action` (the
    action goes to the motors first); it carries its own step, and a caller that never
    calls `after_action` still gets it sent at the next step."""
    rt = PolicyRuntime(ScriptedPolicy(), RuntimeConfig(inference=THREAD, torch_threads=None))
    with rt:
        rt.start_episode(None)
        rt.get_action(_ctx(0))                   # no chunk yet: the first request goes at once
        assert rt.executor.busy
        deadline = time.monotonic() + 10
        s = 1
        while rt.active is None and time.monotonic() < deadline:
            rt.get_action(_ctx(s))
            s += 1
            time.sleep(0.01)
        while not rt._needs_plan(s):             # run the chunk until the next plan is due
            rt.get_action(_ctx(s))
            s += 1
        plans = rt.stats["plans"]
        rt.get_action(_ctx(s))
        assert not rt.executor.busy and rt._deferred is not None       # the action went out, no request yet
        rt.after_action()
        assert rt.executor.busy and rt._deferred is None
        while rt.stats["plans"] == plans and time.monotonic() < deadline:
            rt.get_action(_ctx(s + 1))
            time.sleep(0.01)
        assert rt.active.frame_step == s                             # planned from the step that asked
        while not rt._needs_plan(s + 2):
            s += 1
        rt.get_action(_ctx(s + 2))                # deferred, and this caller skips after_action ...
        rt.get_action(_ctx(s + 3))                # ... so the next step sends it
        assert rt.executor.busy and rt._deferred is None
