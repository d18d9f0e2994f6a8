"""Simulation of the sampled-data closed loop: scenarios (:mod:`.scenarios`), numeric inputs
(:mod:`.inputs`) and the chunked runner (:mod:`.runner`)."""
