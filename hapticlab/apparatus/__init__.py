"""The 2-DoF manipulandum: admittance and position modes, perturbations, safety."""
