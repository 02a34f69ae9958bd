"""multi_headset_sync: a shared world frame for a group of headsets."""
