from eha.services.denoiser.service import main

raise SystemExit(main())
