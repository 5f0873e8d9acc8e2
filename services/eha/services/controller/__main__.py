from eha.services.controller.service import main

raise SystemExit(main())
