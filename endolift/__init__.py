"""EndoLIFT layer: the policy (PaliGemma 2 prefix + latent-conditioned rectified-flow
expert), its training, inference and offline evaluation, the training data loader,
and the console entry point. May import `twin` and `teleop`; the network code
(config, prefix, expert, losses, model) imports neither, so it runs on a GPU box
without the simulator."""
