"""The mobile base: the TurtleBot3 Waffle's differential drive under the arm (docs/mobile.md)."""
