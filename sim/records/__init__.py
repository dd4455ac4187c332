"""Run records: the MCAP recorder and reader, the trajectory and velocity figures, and the live
Foxglove view."""
