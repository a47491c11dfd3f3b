"""The live view: the Foxglove topics and messages (`topics`), the WebSocket server
(`server`), the shipped layout (`layout`)."""
