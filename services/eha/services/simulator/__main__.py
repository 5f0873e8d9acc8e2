from eha.services.simulator.service import main

raise SystemExit(main())
