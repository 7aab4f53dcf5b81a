"""Training the policy on recorded sessions: the data loader (`data`: frame,
instruction, previous action and the next 32 normalized actions with their horizon
mask, on the paper's episode-level split) and the training loop (`trainer`: base
imitation, then instruction conditioning; exact resume).

Imports `endolift.policy`, and `teleop.sessions` to read the files; nothing of the
runtime, supervisor or evaluation."""
