import sys

from services.calibration.service import main

sys.exit(main())
