"""Training the policy on recorded sessions: the data loader (`data`: frame,
instruction, previous action and the next 32 normalized actions with their horizon
mask, on the paper's episode-level split; `frame_cache` at the policy's resolution),
the training loop (`trainer`: base imitation, then instruction conditioning; exact
resume), the views that change samples per visit (`mirror`, `color_jitter`), DAgger in
the twin (`dagger`) and counterfactual labels for recorded sessions (`relabel`: the
demonstrator's action under the other instruction, by exact replay).

Imports `endolift.policy`, `endolift.runtime` and `endolift.supervisor` (DAgger drives
through them), and `teleop`/`twin` to read, replay and label sessions; nothing of the
evaluation."""
