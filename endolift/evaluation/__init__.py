"""Measuring a policy: offline metrics on the held-out test split (`offline`), the
closed-loop phantom trials with exact statistics (`closed_loop`), and the 0.5-s
action-transition graphs (`transition_graph`).

The top of the policy layer: may import every other part of `endolift` (the runtime
and supervisor for closed-loop trials, the training loader for offline metrics)."""
