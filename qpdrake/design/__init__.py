"""Choosing and verifying the followers' gains: linearization and minimal coordinates,
controllability (the named uncontrollable modes), structured LQR on the design model,
refinement and Hurwitz checks on Drake's linearization of the whole loop. Imports model/
and control/."""
