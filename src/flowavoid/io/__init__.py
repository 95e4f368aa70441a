"""Reading and writing data: flow files, benchmark layouts, video, events."""
