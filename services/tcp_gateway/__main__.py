import sys

from services.tcp_gateway.service import main

sys.exit(main())
