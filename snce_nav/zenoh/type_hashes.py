"""RIHS01 type hashes of the bridged interfaces, generated from rosidl's type descriptions by
``python -m snce_nav.zenoh.dialect``; the fallback of ``dialect.type_hash`` on machines without ROS
interfaces. Do not edit: the tests compare it with the installed interfaces."""
SHIPPED_TYPE_HASHES: dict[str, str] = {
    'geometry_msgs/msg/Twist': 'RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a',
    'geometry_msgs/msg/TwistStamped': 'RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64',
    'nav_msgs/msg/Odometry': 'RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0',
    'snce_nav_msgs/msg/CrowdState': 'RIHS01_c4960d03c99b806e63f8547f2de2a087e1293b44c6765c2423c498e7ed9fe191',
    'snce_nav_msgs/msg/EpisodeStatus': 'RIHS01_3c4c87ce46a7cd7d25b613392f6257b58af840ccdc322b49931de35f6b6c3483',
    'snce_nav_msgs/srv/ResetEpisode': 'RIHS01_ffcb1db25fbf053b0c092a55a0455eb00f461ea5e5ce2b3865688583bd34ce0d',
    'visualization_msgs/msg/MarkerArray': 'RIHS01_86cb8800b6fb05b5eff1abd7a56f62a5641d3ae9a1c29e78e67e704f1d067dcf',
}
