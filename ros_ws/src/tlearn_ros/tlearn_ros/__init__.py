"""The ROS 2 plumbing every tlearn node shares (no node of its own): QoS profiles
(``qos``), parameters (``parameters``), message conversions (``messages``), warnings by kind
(``fault_log``), spinning (``spinning``), ``main()`` of a node (``node_main``) and node
processes (``processes``)."""
