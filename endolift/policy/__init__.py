"""The EndoLIFT policy (paper, "Method"): the image-language prefix (transformers'
PaliGemma 2 classes with LoRA via peft, `prefix`, and the CPU preset's offline
`tokenizer`), the latent-conditioned rectified-flow action expert (`action_expert`),
the training objective (`losses`), the model that joins them (`model`), its
configuration and presets (`config`), saving and loading (`checkpoint`), and `Policy`
for inference (`policy`). `paraphrases` holds the instruction language the policy is
conditioned and evaluated on (also the tokenizer's corpus); `bench` times a chunk.

Imports nothing of `teleop` or `twin` but their plain definitions (instruction strings
and the axial mode), and no other part of `endolift`: the network runs on a machine
without the simulator. `Policy`, `SHIPPED`, `REALTIME` and the one policy interface every
method implements (`interface`: `Chunk`, `PolicyInputs`; `endolift.policies.load_policy`
loads any) are importable from here; they load lazily, so the light modules (config) do not pull in torch and transformers."""

_LAZY = ("Policy", "SHIPPED", "REALTIME")


def __getattr__(name: str):
    if name in ("Chunk", "PolicyInputs"):     # the interface: light
        from endolift.policy import interface

        return getattr(interface, name)
    if name in _LAZY:
        from endolift.policy import policy

        return getattr(policy, name)
    raise AttributeError(f"module 'endolift.policy' has no attribute {name!r}")


__all__ = list(_LAZY) + ["Chunk", "PolicyInputs"]
