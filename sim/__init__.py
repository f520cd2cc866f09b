"""Software-in-the-loop plant: model (1)-(5) with a nonsmooth (Moreau–Jean) integrator,
perturbations, encoder and actuator models."""
