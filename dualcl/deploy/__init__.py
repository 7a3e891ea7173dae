"""Deployment: export a trained actor (ONNX + safetensors + metadata), see dualcl.deploy.export."""
