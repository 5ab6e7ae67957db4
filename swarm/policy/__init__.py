"""Search methods as policies: the paper's hierarchy, its variant and the baselines.

Pure (no I/O, no clock, no network): ``base`` (the interface the run loop
flies), ``paper`` (the paper's hierarchy and paper-consensus+), ``baselines``
(PSO, moth, random walk), ``methods`` (names to policies).
"""
