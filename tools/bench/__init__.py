"""The benchmark engines behind ``ehpv bench ...``: each measures and returns its figures."""
