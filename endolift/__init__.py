"""EndoLIFT layer: the console entry point and the training data loader (`data`); the
policy, training, runtime, supervisor and evaluation build on them."""
