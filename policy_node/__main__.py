from policy_node.node import main

main()
