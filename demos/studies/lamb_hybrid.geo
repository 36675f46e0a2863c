// Lamb's problem across the FE / MCA interface (hybrid/lamb.py, demos/lamb_hybrid.py):
// FE half-space x < zig-zag, MCA x > zig-zag. The interface is the zig-zag column of a
// hexagonal packing of size d through the source (0, 0): row r at y = -r sqrt(3)/2 d has its
// interface automaton at x = (r mod 2) d / 2; one segment (= one automaton size) per row.
DefineConstant[ d = 1.0, rows = 52, half_width = 56.0 ];
r3 = Sqrt(3) / 2;
For r In {0:rows-1}
  Point(1000 + r) = {Fmod(r, 2) * d / 2, -r * r3 * d, 0, d};
EndFor
zz[] = {};
For r In {0:rows-2}
  Line(1000 + r) = {1000 + r, 1001 + r};
  Transfinite Curve{1000 + r} = 2;
  zz[] += {1000 + r};
EndFor
yb = -(rows - 1) * r3 * d;
Point(1) = {-half_width, yb, 0, d};
Point(2) = {-half_width, 0, 0, d};
Point(3) = {half_width, yb, 0, d};
Point(4) = {half_width, 0, 0, d};
Line(1) = {1000 + rows - 1, 1};
Line(2) = {1, 2};
Line(3) = {2, 1000};
Line(4) = {1000 + rows - 1, 3};
Line(5) = {3, 4};
Line(6) = {4, 1000};
Curve Loop(1) = {zz[], 1, 2, 3};
Plane Surface(1) = {1};
Curve Loop(2) = {zz[], 4, 5, 6};
Plane Surface(2) = {2};
Physical Surface("fe") = {1};
Physical Surface("mca") = {2};
Physical Curve("interface") = {zz[]};
Physical Curve("fe_bottom") = {1};
Physical Curve("fe_left") = {2};
Physical Curve("fe_top") = {3};
Physical Curve("mca_bottom") = {4};
Physical Curve("mca_right") = {5};
Physical Curve("mca_top") = {6};
Mesh.Algorithm = 6;
