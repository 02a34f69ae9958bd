"""paths: the site's motion paths, learned from confirmed tracks."""
