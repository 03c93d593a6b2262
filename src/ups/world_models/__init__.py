"""World models: predict the observations an action plan leads to (latent model, simulator)."""
