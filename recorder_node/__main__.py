from recorder_node.node import main

main()
