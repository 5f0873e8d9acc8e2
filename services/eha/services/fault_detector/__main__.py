from eha.services.fault_detector.service import main

raise SystemExit(main())
