from zenoh_bridge.node import main

main()
