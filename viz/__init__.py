"""pneurob.viz: what the robot sees and thinks, for Foxglove and for one picture."""
