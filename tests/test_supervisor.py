"""The trigger supervisor: vital-sign thresholds with debounce and hysteresis, the
two-stage speech path in English and Chinese under ASR noise, and the rules that
switch between the two canonical instructions (and log every decision)."""

import numpy as np
import pytest

from endolift.supervisor.physiology import Abnormality, ThresholdMonitor, VitalsConfig, VitalSigns
from endolift.supervisor.speech import SpeechConfig, Utterance, keep_forward_intent, transcribe, urgent_intent
from endolift.supervisor.trigger_supervisor import Scenario, SupervisorConfig, TriggerSupervisor
from teleop.sessions.events import LogKind
from teleop.instructions import FORWARD_NAVIGATION, URGENT_RETRACTION
from teleop.supervision import MONITOR, RESUME, SPEECH, DirectTriggers

DT = 0.05


def _run(sup, until_s, start_s=0.0):
    """Step the supervisor at 20 Hz; returns [(t, update)] for updates that say something."""
    out = []
    for k in range(int(round(start_s / DT)), int(round(until_s / DT))):
        upd = sup.update(k * DT)
        if upd.log or upd.instruction:
            out.append((k * DT, upd))
    return out


def _switches(updates):
    return [(t, u.instruction, u.data) for t, u in updates if u.instruction]


def test_abnormality_profile_and_bad_signal():
    ab = Abnormality("spo2", 2.0, 84.0, ramp_s=1.0, hold_s=2.0, recover_s=1.0)
    assert [ab.weight(t) for t in (1.9, 2.5, 3.0, 4.9, 5.5, 6.5)] == pytest.approx([0, 0.5, 1, 1, 0.5, 0])
    with pytest.raises(ValueError, match="unknown vital sign 'bp'"):
        Abnormality("bp", 0.0, 1.0)


def test_monitor_debounces_short_spikes_and_needs_time_to_normalize():
    cfg = VitalsConfig(debounce_s=0.3, normalized_s=2.0)
    mon = ThresholdMonitor(cfg)
    normal = {"heart_rate": 78.0, "spo2": 98.0, "airway_pressure": 14.0}
    low = {**normal, "spo2": 85.0}
    # 0.2 s below the limit: no alarm
    seq = [normal] * 10 + [low] * 4 + [normal] * 10
    assert not any(mon.update(k * DT, v).alarm for k, v in enumerate(seq))
    mon.reset()
    readings = [mon.update(k * DT, v) for k, v in enumerate([normal] * 10 + [low] * 20 + [normal] * 60)]
    alarms = [k for k, r in enumerate(readings) if r.alarm]
    assert alarms == [16]                 # below from step 10; 0.3 s later, once (an edge, not a level)
    assert readings[12].abnormal == ("spo2",)
    normalized = [k for k, r in enumerate(readings) if r.normalized]
    assert normalized[0] == 70            # back inside the bands at step 30, + 2 s


def test_vitals_are_seeded_and_carry_the_abnormality():
    a = VitalSigns(VitalsConfig(), (Abnormality("heart_rate", 1.0, 150.0, ramp_s=0.0),), seed=3)
    b = VitalSigns(VitalsConfig(), (Abnormality("heart_rate", 1.0, 150.0, ramp_s=0.0),), seed=3)
    sa = [a.sample(k * DT) for k in range(60)]
    sb = [b.sample(k * DT) for k in range(60)]
    assert sa == sb
    assert max(abs(s["heart_rate"] - 78) for s in sa[:19]) < 8        # baseline with noise
    assert all(s["heart_rate"] > 140 for s in sa[21:])


def test_monitor_alarm_switches_to_urgent_retraction_with_its_latency_logged():
    sup = TriggerSupervisor(SupervisorConfig(), Scenario(abnormalities=(Abnormality("spo2", 1.0, 84.0, ramp_s=0.5),)))
    sup.start_episode(0.0, FORWARD_NAVIGATION)
    ups = _run(sup, 3.0)
    (t, instr, data), = _switches(ups)
    assert instr == URGENT_RETRACTION
    # SpO2 crosses 90 % about 0.29 s into the ramp, then the 0.3 s debounce
    assert 1.5 <= t <= 1.75 and data["onset_s"] == 1.0
    assert data["trigger_to_switch_ms"] == pytest.approx((t - 1.0) * 1e3)
    kinds = [k for _, u in ups for k, _ in u.log]
    assert kinds == [LogKind.MONITOR]


@pytest.mark.parametrize("text, last_unit", [("stop", 0), ("stop, pull back", 0), ("please retract now", 1),
                                             ("停", 0), ("停下！快后退", 0), ("退回来", 1)])
def test_urgent_speech_is_caught_word_by_word_from_the_partial_hypothesis(text, last_unit):
    cfg = SupervisorConfig(speech=SpeechConfig(char_error_rate=0.0))
    sup = TriggerSupervisor(cfg, Scenario(utterances=(Utterance(1.0, text, 0.8),)))
    sup.start_episode(0.0, FORWARD_NAVIGATION)
    (t, instr, data), = _switches(_run(sup, 4.0))
    assert instr == URGENT_RETRACTION
    # the urgent phrase ends at unit `last_unit`; it is in the partial 0.3 s after that unit starts
    assert t == pytest.approx(1.0 + last_unit * cfg.speech.seconds_per_unit + cfg.speech.partial_latency_s)


def test_stage_one_has_high_recall_under_asr_noise_and_ignores_neutral_speech():
    cfg = SpeechConfig(char_error_rate=0.05)
    rng = np.random.default_rng(0)
    phrases = ["stop", "stop now", "pull back", "retract", "abort", "停", "后退", "撤回"]
    hits = [urgent_intent(transcribe(Utterance(0, p, 0.6), cfg, rng), cfg)[0] for p in phrases for _ in range(25)]
    assert np.mean(hits) >= 0.95
    neutral = ["keep going forward", "looks good", "continue forward", "继续前进", "nice view"]
    assert not any(urgent_intent(transcribe(Utterance(0, p, 0.9), cfg, rng), cfg)[0] for p in neutral for _ in range(10))


def test_keep_forward_needs_confidence_and_normalized_physiology_inside_the_window():
    cfg = SupervisorConfig(confirm_window_s=3.0, speech=SpeechConfig(char_error_rate=0.0))
    # desaturation from 1 s, held 6 s: at the 3 s resume request physiology is still abnormal
    scen = Scenario(abnormalities=(Abnormality("spo2", 1.0, 84.0, ramp_s=0.2, hold_s=6.0, recover_s=0.5),),
                    utterances=(Utterance(3.0, "keep going forward", 0.95),      # rejected: window ends first
                                Utterance(9.0, "keep going forward", 0.5),       # ignored: low confidence
                                Utterance(10.0, "继续前进", 0.95)))               # accepted once normal
    sup = TriggerSupervisor(cfg, scen, seed=1)
    sup.start_episode(0.0, FORWARD_NAVIGATION)
    ups = _run(sup, 16.0)
    sw = _switches(ups)
    assert [s[1] for s in sw] == [URGENT_RETRACTION, FORWARD_NAVIGATION]
    decisions = [d["decision"] for _, u in ups for k, d in u.log if k == LogKind.SUPERVISOR]
    assert decisions == ["resume rejected", "resume"]
    speech = [d for _, u in ups for k, d in u.log if k == LogKind.SPEECH]
    assert [d["intent"] for d in speech] == ["KEEP_FORWARD", "ignored", "KEEP_FORWARD"]
    # resumed after normalization (recovered at ~7.7 s, normal for 2 s) and after stage 2 of the third
    assert sw[1][0] >= 10.0 + Utterance(10.0, "继续前进").duration_s(cfg.speech) + cfg.speech.final_latency_s - 1e-9


def test_requests_from_keys_go_through_detection():
    sup = TriggerSupervisor()
    sup.start_episode(0.0, FORWARD_NAVIGATION)
    sup.request(MONITOR, {"signal": "heart_rate", "value": 160.0}, 0.5)
    (t, instr, data), = _switches(_run(sup, 3.0))
    assert instr == URGENT_RETRACTION and data["onset_s"] == 0.5 and t > 0.5 + 0.3
    sup.request(RESUME, {}, 3.0)               # physiology still abnormal (held 4 s): not yet
    assert not _switches(_run(sup, 5.0, start_s=3.0))
    with pytest.raises(ValueError, match="unknown trigger request"):
        sup.request("telepathy", {}, 0.0)


def test_direct_triggers_switch_on_the_next_update():
    d = DirectTriggers()
    d.start_episode(0.0, FORWARD_NAVIGATION)
    d.request(SPEECH, {"utterance": "stop"}, 1.0)
    upd = d.update(1.05)
    assert upd.instruction == URGENT_RETRACTION and upd.log[0][0] == LogKind.SPEECH
    assert upd.data["trigger_to_switch_ms"] == pytest.approx(50.0)
    assert d.update(1.1).instruction is None
    d.request(RESUME, {}, 2.0)
    assert d.update(2.05).instruction == FORWARD_NAVIGATION


def test_keep_forward_rejects_mixed_or_unclear_speech():
    cfg = SpeechConfig(char_error_rate=0.0, confidence_sd=0.0)
    rng = np.random.default_rng(0)
    ok = lambda text, conf=0.95: keep_forward_intent(transcribe(Utterance(0, text, conf), cfg, rng), cfg)[0]  # noqa: E731
    assert ok("keep going forward") and ok("继续前进")
    assert not ok("keep going forward", 0.7)
    assert not ok("stop, don't keep going forward")
    assert not ok("maybe later")
