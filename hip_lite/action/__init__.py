"""Action planning (paper section 2.3): image encoders and the inverse dynamics p_psi."""
