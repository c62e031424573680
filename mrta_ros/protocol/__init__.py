"""The pure distributed loop (no rclpy): record codecs, fleet proxies, sessions."""
