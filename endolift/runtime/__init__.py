"""EndoLIFT in control: the receding-horizon runtime as a `teleop` control source
(`policy_runtime`: chunks, the standby chunk for the other instruction, the safety
clamp, faults), how it gets its plans (`inference`: a separate process, a thread or
lockstep), the hand-off demo (`handoff`), its ex-vivo table computed from the session
alone (`trigger_report`) and its timeline figure (`timeline`).

Imports `endolift.policy` (lazily, in the inference process), `endolift.supervisor`
and `teleop`; nothing of evaluation."""
