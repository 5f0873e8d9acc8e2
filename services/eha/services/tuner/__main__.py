from eha.services.tuner.service import main

raise SystemExit(main())
