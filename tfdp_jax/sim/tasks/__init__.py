"""The paper's MA² tasks on the shared FR3 tabletop, one file per task."""
