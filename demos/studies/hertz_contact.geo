// Rigid cylinder on an MCA layer glued on an FE block (hybrid/contact_cases.py, contact-hertz):
// FE block [0, W] x [-H_fe, 0] (transfinite, h = d), hexagonal MCA layer [0, W] x [0, H_mca]
// (rows - 1 rows of sqrt(3)/2 d above the interface y = 0), periodic in x.
DefineConstant[ d = 1e-3, nx = 30, rows = 19, fe_n = 10, quads = 0 ];
W = nx * d; H = (rows - 1) * Sqrt(3) / 2 * d; F = fe_n * d;
Point(1) = {0, -F, 0, d}; Point(2) = {W, -F, 0, d}; Point(3) = {W, 0, 0, d}; Point(4) = {0, 0, 0, d};
Point(5) = {W, H, 0, d}; Point(6) = {0, H, 0, d};
Line(1) = {1, 2}; Line(2) = {2, 3}; Line(3) = {3, 4}; Line(4) = {4, 1};
Line(5) = {3, 5}; Line(6) = {5, 6}; Line(7) = {6, 4};
Transfinite Curve{1, 3} = nx + 1; Transfinite Curve{2, 4} = fe_n + 1;
Curve Loop(1) = {1, 2, 3, 4}; Plane Surface(1) = {1};
Transfinite Surface{1} Alternate;
If (quads)
  Recombine Surface{1};
EndIf
Curve Loop(2) = {-3, 5, 6, 7}; Plane Surface(2) = {2};
Physical Surface("bulk") = {1};
Physical Surface("layer") = {2};
Physical Curve("interface") = {3};
Physical Curve("bottom") = {1};
Physical Curve("fe_sides") = {2, 4};
Physical Curve("layer_top") = {6};
