"""formation_keeper.bag package."""
