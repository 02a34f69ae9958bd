import sys

from services.multi_headset_sync.service import main

sys.exit(main())
