"""Physics of the EHPV steering circuit and the plant's sensor/actuator I/O (knows no firmware)."""

from plant.jitcache import ensure_fresh_cache

ensure_fresh_cache()
