"""The offline design chain: trim, linearization, LPV fit, partitions, polytopes, LMIs, artifact."""
