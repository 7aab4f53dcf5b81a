"""The digital twin: scope, phantoms, tip camera, task checks. Imports nothing of ours."""
