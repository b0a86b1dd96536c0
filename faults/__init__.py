"""The fault campaign: a workload, a nemesis and invariants checked on the recorded history."""
