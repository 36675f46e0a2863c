// Two rough bodies sliding (hybrid/rough_sliding.py): bottom to top, FE block, MCA layer (body 0,
// automaton size d, carved below its rough profile), MCA slider (body 1, size d1 = W / (nx + 1),
// carved above its profile), FE block (mesh step d1) carrying the pressure and the spring drive.
// Periodic in x (period W). All lengths come from the study ([geometry.parameters]).
DefineConstant[ d = 1e-3, d1 = 1e-3, nx = 16, W = 16e-3, H0 = 3.46e-3, y0 = 4.5e-3, H1 = 4.3e-3,
                F0 = 4e-3, F1 = 4e-3, nf0 = 4, nf1 = 4 ];
yt = y0 + H1;
Point(1) = {0, -F0, 0, d}; Point(2) = {W, -F0, 0, d}; Point(3) = {W, 0, 0, d}; Point(4) = {0, 0, 0, d};
Point(5) = {W, H0, 0, d}; Point(6) = {0, H0, 0, d};
Point(7) = {0, y0, 0, d1}; Point(8) = {W, y0, 0, d1}; Point(9) = {W, yt, 0, d1}; Point(10) = {0, yt, 0, d1};
Point(11) = {W, yt + F1, 0, d1}; Point(12) = {0, yt + F1, 0, d1};
Line(1) = {1, 2}; Line(2) = {2, 3}; Line(3) = {3, 4}; Line(4) = {4, 1};
Line(5) = {3, 5}; Line(6) = {5, 6}; Line(7) = {6, 4};
Line(8) = {7, 8}; Line(9) = {8, 9}; Line(10) = {9, 10}; Line(11) = {10, 7};
Line(12) = {9, 11}; Line(13) = {11, 12}; Line(14) = {12, 10};
Transfinite Curve{1, 3} = nx + 1; Transfinite Curve{2, 4} = nf0 + 1;
Transfinite Curve{10, 13} = nx + 2; Transfinite Curve{12, 14} = nf1 + 1;
Curve Loop(1) = {1, 2, 3, 4}; Plane Surface(1) = {1}; Transfinite Surface{1} Alternate;
Curve Loop(2) = {-3, 5, 6, 7}; Plane Surface(2) = {2};
Curve Loop(3) = {8, 9, 10, 11}; Plane Surface(3) = {3};
Curve Loop(4) = {-10, 12, 13, 14}; Plane Surface(4) = {4}; Transfinite Surface{4} Alternate;
Physical Surface("fe_lower") = {1};
Physical Surface("layer") = {2};
Physical Surface("slider") = {3};
Physical Surface("fe_upper") = {4};
Physical Curve("interface_lower") = {3};
Physical Curve("interface_upper") = {10};
Physical Curve("bottom") = {1};
Physical Curve("top") = {13};
Physical Curve("fe_left") = {4, 14};
Physical Curve("fe_right") = {2, 12};
