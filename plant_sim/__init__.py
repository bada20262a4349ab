"""The nonlinear flexible hypersonic vehicle: parameters, model, integrators, plant process."""
