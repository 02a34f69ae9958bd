import sys

from services.lidar_ingest.service import main

sys.exit(main())
