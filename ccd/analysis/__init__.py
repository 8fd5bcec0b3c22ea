"""Analysis of a saved design: deployment, robustness certificate, adversarial check."""
