"""The closed loop: integrators, the record, simulate(), the step-size (stability) check."""
