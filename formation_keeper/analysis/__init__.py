"""formation_keeper.analysis package."""
