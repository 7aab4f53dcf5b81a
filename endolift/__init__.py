"""The EndoLIFT layer: the policy and everything around it. May import `twin` and
`teleop`; neither imports it.

    policy/       config, PaliGemma 2 prefix (LoRA) and tokenizer, the action expert,
                  losses, model, checkpoint, `Policy`, the instruction paraphrases
    training/     data loader and frame cache, training loop (base imitation, instruction
                  conditioning), DAgger
    supervisor/   simulated physiology monitor, speech, the trigger supervisor
    runtime/      receding-horizon runtime, its inference process, the closed-loop
                  protocol episode, the hand-off demo, its table and timeline
    evaluation/   offline metrics, closed-loop trials, transition graphs
    stats.py      exact statistics (Clopper-Pearson, Fisher), used by runtime and evaluation
    errors.py     `PolicyError`
    cli.py        the console entry point `endolift-twin` and the policy layer's commands

Subpackages point one way: policy <- runtime <- training (DAgger rolls the runtime
out), runtime <- evaluation, supervisor <- runtime; the closed-loop evaluator reaches
DAgger from cli.py, so training and evaluation do not import each other; a test checks
it."""
