"""Recorded transitions: the final batch a teacher hands over (``final_batch``), the one
Arrow schema that carries it on the wire and in expert datasets (``schema``), and the wire's
sizes and compressed form (``wire``). Numpy and pyarrow only: no torch, no Ray."""
