"""Setting up a site: a sensor's pose from its own data (``arcas survey``), several sensors registered into
one frame (``arcas register``), and the site file ``arcas up --site-file`` reads. The point-cloud work is
Open3D's (RANSAC planes, voxels, normals, FPFH, ICP); the live pipeline never imports it."""
