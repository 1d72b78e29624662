"""Float reference of the ddmr-hil project: plant, paper controllers, scenarios, metrics, plots."""
