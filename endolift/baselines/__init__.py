"""The paper's baselines ("Baselines and Ablations") behind the one policy interface
(`endolift.policy.interface`): the language-to-bit routers in front of a frozen EndoLIFT
(`routers`). The no-VTL and ModeFlag ablations are EndoLIFT variants
(`endolift.policy.config.VARIANTS`)."""
