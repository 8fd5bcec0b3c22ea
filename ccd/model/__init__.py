"""The plant model: problem description and the sampled plant every consumer uses."""
