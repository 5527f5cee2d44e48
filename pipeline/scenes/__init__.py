"""Stage 1: containers, fluid shapes, scene specs and their sampling."""
