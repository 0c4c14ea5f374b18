"""rovlog — record, replay and inspect dives of an autonomous fish-tracking ROV."""
