from sim_node.node import main

main()
