"""Networks and the models built from them: diffusion prior, skill policy, discriminator."""
