"""The EndoLIFT layer: the console entry point (`endolift.cli`) and, as it grows, the
policy, training, runtime, supervisor and evaluation. May import `twin` and `teleop`."""
