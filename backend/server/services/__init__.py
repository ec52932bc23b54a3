"""What several routers share (one module per concern); routers never import each other."""
