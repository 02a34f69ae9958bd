import sys

from services.foxglove.service import main

sys.exit(main())
