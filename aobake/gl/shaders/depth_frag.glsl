#version 330
// Depth only: the rasterizer writes gl_FragCoord.z.
void main() {
}
