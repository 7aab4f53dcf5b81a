"""The external trigger supervisor (paper, "External Trigger Supervisor and Instruction
Switching"), outside the network: simulated vital signs and their threshold monitor
(`physiology`), simulated speech with an ASR channel and the two-stage intent path
(`speech`), and the supervisor that turns their events into one of the two canonical
instructions (`trigger_supervisor`).

Plugs into `teleop.supervision.Supervisor`; imports `teleop` for that interface and
the instruction strings, nothing of the policy."""
