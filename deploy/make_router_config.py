#!/usr/bin/env python3
"""Print the Zenoh router config of a secure fleet (agent/link/router_config.py has the rules).

python deploy/make_router_config.py --fleet lab --robots leader,f1,f2 > deploy/zenoh/router.json5
"""

import sys

from agent.link.router_config import main

if __name__ == "__main__":
    sys.exit(main())
