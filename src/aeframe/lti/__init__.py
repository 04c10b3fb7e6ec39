"""Generic linear time-invariant systems (layer ``lti``): containers and numerics, no aircraft knowledge."""
