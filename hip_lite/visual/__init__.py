"""Visual planning (paper section 2.2): the video autoencoder, diffusion, grounding, g_psi and the video planner."""
