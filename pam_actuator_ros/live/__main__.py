from .foxglove_bridge import main

raise SystemExit(main())
