from eha.services.io_bridge.service import main

raise SystemExit(main())
