"""Task planning (paper section 2.1): the language model, its subgoal proposals and the classifier f_phi."""
