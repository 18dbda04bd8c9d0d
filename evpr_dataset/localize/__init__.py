"""Live place recognition against a prior traverse (see :mod:`evpr_dataset.localize.core`)."""
