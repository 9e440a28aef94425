"""The message catalogue of ``zhangbench explain`` and its lessons: one dict per language.

Every text a learner reads is here, keyed by a message id, in English
(``"en"``) and Chinese (``"zh"``); code picks a language by key, never by an
``if``. Numbers never live in a message: they are formatted once by the
caller and passed as ``{placeholders}``, so both languages print the same
numbers (a test checks that both catalogues have the same keys, the same
placeholders and the same digits).

Equation numbers: "Zhang" is Z. Zhang, "A Flexible New Technique for Camera
Calibration", MSR-TR-98-71 (1998) / IEEE TPAMI 22(11) 2000; "seed" is the
Chinese walk-through in ``../shared/seed/`` (its equations 0.1-0.22).
The Chinese uses the standard terms: 单应矩阵 (homography), 内参矩阵
(intrinsic matrix), 畸变系数 (distortion coefficients), 重投影误差
(reprojection error), 最大似然估计 (maximum likelihood estimation),
列文伯格-马夸尔特 (Levenberg-Marquardt).
"""

from __future__ import annotations

import string

LANGUAGES = ("en", "zh")

EN = {
    # ---------------------------------------------------------------- walk-through
    "title": "Zhang's method, stage by stage: {source}",
    "input": "{n_views} views, {n_points} points, image {width} x {height} px; model: {model}",
    "truth_known": "The truth is known (a dataset): every stage stands beside it, with its error.",
    "view_chosen": "Homography and rows of V shown for view {view}.",
    "col_value": "value",
    "col_truth": "truth",
    "col_error": "error",
    "col_stddev": "std. dev.",
    "col_view": "view",
    "fixed": "(fixed)",
    "converged": "converged",
    "not_converged": "NOT converged",
    "seed_typo": "Note on the seed: in its (0.10) the first fraction should read h_1^T P^W / h_3^T P^W "
                 "(the third row of H divides both coordinates).",
    "s1_title": "1. Homographies (one per view)",
    "s1_cite": "Zhang: eq. (2), s m = H M with H = K [r1 r2 t]; Appendix A. Seed: (0.8)-(0.12).",
    "s1_text": "Each view's board plane maps to the image by a homography H. Both point sets are first moved "
               "to their centroid and scaled to mean distance sqrt(2) (Hartley's normalisation, T_board and "
               "T_image); the 2N x 9 system L x = 0 then gives the normalised H as the singular vector of the "
               "smallest singular value, and a Gauss-Newton step lowers the geometric error.",
    "s1_norm": "Normalising transforms of view {view}:",
    "s1_sv": "Singular values of the normalised L of view {view} (the last is |L x| at the solution; the "
             "second-to-last must be well above it):",
    "s1_H": "H of view {view} (scaled to H33 = 1):",
    "s1_H_truth": "the truth's K [r1 r2 t] (scaled to H33 = 1):",
    "s1_rms": "Reprojection error of H of view {view}: {rms_dlt} px after the DLT, {rms} px after refinement.",
    "s1_H_err": "Relative error of H against the truth's K [r1 r2 t]: {err} (lens distortion bends the "
                "image, so a homography cannot fit it exactly).",
    "s1_all": "Reprojection RMS of every view's H, px:",
    "s2_title": "2. The closed form: B = K^-T K^-1 from the homographies",
    "s2_cite": "Zhang: eqs. (3)-(4) (h1^T B h2 = 0, h1^T B h1 = h2^T B h2), (6) b, (7) v_ij, (8)-(9) V b = 0, "
               "Appendix B. Seed: (0.15)-(0.20).",
    "s2_text": "r1 and r2 are orthonormal, so every H gives two linear equations in the six entries "
               "b = [B11, B12, B22, B13, B23, B33] of the symmetric B. The homographies are first multiplied "
               "by N (the image scaled to about unit size around its centre) so that the entries of B are of "
               "similar size; b is the singular vector of V with the smallest singular value.",
    "s2_N": "Conditioning transform N:",
    "s2_rows": "Rows of view {view} (N H scaled to unit norm):",
    "s2_V": "V ({rows} x 6), the rows v_12 of all views, then the rows v_11 - v_22:",
    "s2_sv": "Singular values of V:",
    "s2_unknowns": "Unknowns of this model: {unknowns}. Singular values of V restricted to them:",
    "s2_cond": "Condition number sigma_1 / sigma_(m-1) = {cond} (the smallest singular value, {smallest}, is "
               "the residual of V b = 0; the one before it says how well b is determined).",
    "s2_b": "b (unit norm, sign chosen so that B11 > 0):",
    "s2_B": "B:",
    "s2_appB": "Appendix B on the conditioned B (these are the intrinsics of N K):",
    "s2_back": "Back to pixels, K = N^-1 (N K) (the closed-form intrinsic matrix):",
    "s2_rms": "Reprojection RMS with the closed-form K, the poses of stage 3 and no distortion: {rms} px.",
    "s2_proj": "Projection error field of the closed form against the truth: RMS {proj} px.",
    "s2_refused": "The closed form refuses these views:",
    "s2_fallback": "The full closed form has no answer here ({why}). Zhang's paper allows fewer unknowns "
                   "(Section 3.1): with the principal point at the image centre and no skew, B is diag(1/fx^2, "
                   "1/fy^2, 1) and the same two equations per view give fx and fy by linear least squares, the "
                   "start OpenCV's initIntrinsicParams2D takes. It is only a start: stage 5 refines every "
                   "parameter, the principal point too.",
    "s2_back_constrained": "The constrained closed form's intrinsics (the start of the refinement):",
    "s3_title": "3. The poses from K^-1 H",
    "s3_cite": "Zhang: Section 3.1 (r1 = lambda K^-1 h1, r2 = lambda K^-1 h2, r3 = r1 x r2, t = lambda K^-1 h3, "
               "lambda = 1 / |K^-1 h1|) and Appendix C (the nearest rotation). Seed: (0.21).",
    "s3_text": "With noise Q = [r1 r2 r3] is not a rotation. Appendix C replaces it by the nearest rotation in "
               "the Frobenius norm, R = U W^T from the SVD Q = U S W^T. The orthonormality error is "
               "|Q^T Q - I| before and |R^T R - I| after.",
    "s3_Q": "Q of view {view} before the nearest rotation, and R after:",
    "s3_table": "Per view: orthonormality error before and after, rotation vector (rad), translation:",
    "s3_truth": "Per view against the truth: rotation error (deg), translation error (board units):",
    "s4_title": "4. Linear estimate of the radial distortion",
    "s4_cite": "Zhang: Section 3.3, eqs. (11)-(13) (D k = d, solved by least squares). Seed: (0.3).",
    "s4_text": "With the ideal (distortion-free) pixels of stages 2-3, each observed point gives two linear "
               "equations in k1 and k2; the other terms start at 0.",
    "s4_rms": "Reprojection RMS after the linear radial estimate: {rms} px.",
    "s4_proj": "Projection error field after the linear radial estimate: RMS {proj} px.",
    "s4_lens": "Lens {lens}, coefficients {coeffs}: the linear estimate gives {estimated}; {zero} start at 0 "
               "(with them at 0 the model is Zhang's two-term radial one) and are found by stage 5.",
    "fe_title": "1-4. A fisheye's start: an equidistant initialisation",
    "fe_title_refused": "3-4. The closed form refused this lens's raw points: an equidistant start",
    "fe_text_refused": ("Zhang's closed form found B not positive definite on the raw points (a wide lens bends them "
                        "too far from one homography per view), so the pipeline starts from the equidistant lens "
                        "r = f theta instead, with the {lens} coefficients at 0."),
    "fe_text": ("Zhang's closed form assumes a pinhole camera, so it does not apply to the raw points of a fisheye "
                "(a board far off the axis lands much nearer the centre than a pinhole would put it). The pipeline "
                "starts instead from the equidistant lens r = f theta, the fisheye closest to every real one."),
    "fe_method": "Initialisation used: {method}. Its focal length: f = {f} px; the start:",
    "s5_title": "5. Maximum likelihood by Levenberg-Marquardt",
    "s5_cite": "Zhang: eq. (10), with the distortion of Section 3.3 (the complete maximum likelihood "
               "estimation). Seed: (0.22).",
    "s5_text": "All intrinsics and all poses are refined together by minimising the sum of squared "
               "reprojection errors; the Schur complement eliminates the poses at each step.",
    "s5_cost": "Cost F (sum of squared residuals, px^2) per iteration:",
    "s5_stop": "{iterations} iterations, {status}; the optimiser says: {message}",
    "s5_final": "Final values with their standard deviations:",
    "s5_rms": "RMS reprojection error: {rms} px.",
    "s5_warp": "With --board-warp the board is not taken as flat: mrcal's bow z = x_m (1 - u^2) + y_m (1 - v^2) "
               "(u, v in [-1, 1] across the corner grid) adds two columns to the Jacobian, shared by every view like "
               "the intrinsics. Fitted: x_m = {x} +- {sx} mm, y_m = {y} +- {sy} mm.",
    "s5_twin": "What limits this RMS? zhangbench twin IMAGES/ --board COLSxROWS:SQUARE_M renders a twin of the "
               "calibration (its camera and poses, with the levels, noise, blur, light falloff and JPEG quality "
               "measured in your images) and splits the RMS into what those explain and what they leave.",
    "s5_true": "RMS against the true (noise-free) corners: {rms_true} px; projection error field: RMS {proj} px, "
               "max {pmax} px.",
    "s5_refused": "The refinement refuses:",
    "reason": "Why: {reason}",
    "detail": "Detail (from the calibrator): {message}",
    # --------------------------------------------------------------------- reasons
    "reason_too_few_points": "too few points or residuals for the free parameters",
    "reason_too_few_views": "fewer views than the closed form of this model needs",
    "reason_degenerate_views": "the views do not constrain the intrinsics (parallel boards, or a critical "
                               "configuration)",
    "reason_collinear_points": "the points of a view lie on one line",
    "reason_not_finite": "NaN or infinite coordinates",
    "reason_mismatched_lengths": "lists or point arrays that must pair up do not",
    "reason_non_planar": "object points that are not on the plane z = 0",
    "reason_bad_shape": "an array of the wrong shape",
    "reason_bad_option": "an option that is not valid",
    "reason_not_positive_definite": "B = K^-T K^-1 is not positive definite: no camera fits the homographies",
    # ------------------------------------------------------------------ lesson file
    "lesson_plots": "Plots",
    "plot_residuals": "Residual vectors (observed minus projected, magnified) after each stage",
    "plot_field": "Projection error field (true ray projected by the estimate, minus the truth) after each stage",
    "plot_cost": "Levenberg-Marquardt cost per iteration",
    "plot_stage_closed_form": "closed form",
    "plot_stage_distortion_init": "after the radial estimate",
    "plot_stage_refined": "after Levenberg-Marquardt",
    "plot_iteration": "iteration",
    "plot_cost_axis": "cost F, px^2",
    "plot_scale": "arrows x{scale}",
    "plot_no_cjk_font": "zhangbench explain: note: no font that draws Chinese is installed, so the plots' labels "
                        "are in English (on Debian: apt-get install fonts-noto-cjk, or bash .ci/setup as root)",
    # ------------------------------------------------------------------ degeneracy
    "deg_list": "Degeneracy cases (zhangbench explain --degenerate CASE):",
    "deg_title": "Degeneracy case: {case}",
    "deg_setup": "Set-up: {views} views; model: {model}.",
    "deg_results": "What each calibrator does on these observations:",
    "deg_refused": "refuses: {message}",
    "deg_unavailable": "unavailable here: {reason}",
    "deg_ok": "fx {fx}, fy {fy}, cx {cx}, cy {cy}; reported RMS {rms} px; RMS to the true corners {rms_true} px; "
              "projection error field RMS {proj} px (edges {edge} px)",
    "deg_nearly": "The same with the boards nearly parallel ({low}-{high} degrees, past the refusal "
                  "threshold): the closed form returns, and so do the others, with the focal length off:",
    "deg_why": "Why, in terms of V and J^T J:",
    "deg_V": "V ({rows} x {cols}, columns normalised): rank {rank}, the closed form needs {needed} (b is the one "
             "null vector); smallest singular values {sv}.",
    "deg_V_dir": "Weakest direction of V orthogonal to the true b (a second null vector when the rank is short): "
                 "{direction}, singular value {sv}.",
    "deg_J": "J^T J at the truth ({cols} parameters, columns normalised): rank {rank} of {cols}; smallest "
             "singular values {sv}.",
    "deg_J_dir": "Weakest direction of J^T J (intrinsic part, largest first): {direction} ({share} of the "
                 "direction lies in the intrinsics).",
    "deg_J_second": "Next weakest intrinsic direction: {direction}.",
    "deg_J_edge": "The direction the projection at the image's edges depends on most, per unit of "
                  "information: {direction}.",
    "deg_J_null": "Dimension of the intrinsics' null space (poses eliminated): {dim}.",
    "deg_bias": "Share of the systematic bias that the parameters absorb (its part in the span of J): {share}; "
                "what is absorbed never shows in the residuals.",
    "deg_verdict": "Least determined intrinsics (unobservable when the null space above is not empty): {names}.",
    "deg_verdict_edge": "The projection at the edges is least determined along: {names}.",
    "deg_bias_dir": "The intrinsics that absorb it (normalised, largest first): {direction}.",
    "deg_sweep_row": "noise {sigma} px, bias {bias} px: reported RMS {rms} px, projection error RMS {proj} px, fx error {fx_err} px",
    "case_one_view": "One view: two equations on B, far too few.",
    "case_two_views_skew": "Two views with the skew estimated: four equations for the five unknowns of K.",
    "case_fronto_parallel": "Boards nearly parallel to the image: the closed form's B is not positive definite "
                            "or V is rank deficient; OpenCV may still return a focal length off by percent "
                            "without a warning.",
    "case_one_axis": "All boards tilted by the same angle about one axis (the image's vertical axis): fx and fy "
                     "trade against each other, only one combination of the focal lengths is determined.",
    "case_centre_only": "Boards only near the image centre: the distortion is extrapolated to the edges, "
                        "where the projection error grows although the reported RMS is small.",
    "case_far_small": "One small board far away: the principal point trades against the focal length and "
                      "the pose.",
    "case_smooth_bias": "A smooth systematic bias (oracle corners, the bias modelled): every board's corners "
                        "pulled toward its centre, as a wrong square size or a biased detector does. White noise "
                        "raises the error and the reported RMS together; the bias raises the error while the "
                        "reported RMS hardly moves, because the parameters absorb it.",
    "case_noise_growing": "Noise and blur growing, rendered (640 x 480, the lens focused far away and its aperture "
                          "opened step by step, corners found by the SB detector): the detector's error grows "
                          "with the blur, and a large share of it is smooth across each board, so the poses and "
                          "intrinsics absorb it and it never shows in the residuals. The reported RMS stays "
                          "sub-pixel and grows by tenths of a pixel; in pixels the projection error grows several "
                          "times more (with some pose draws by several pixels) and fx drifts, by a fraction of a "
                          "percent to over a percent. In ratio both grow by similar factors here: what the RMS "
                          "hides is that the error is many times larger than it, and grows many times more in "
                          "pixels. The reprojection RMS is not the accuracy.",
    "deg_blur_row": "aperture {aperture} mm (blur radius about {blur} px), {views} of {rendered} views detected: "
                    "detector error {det} px; reported RMS {rms} px, projection error RMS {proj} px, fx error "
                    "{fx_err} %; share of the detector's error in the span of J {absorbed} (white noise: {random})",
    "deg_blur_summary": "From the sharpest set to the most blurred: reported RMS x{rms_ratio} ({rms_delta} px more), "
                        "projection error RMS x{proj_ratio} ({proj_delta} px more).",
    "deg_blur_absorbed": "Share of the detector's error (detected minus true corners, most blurred set) in the span "
                         "of J: {share}, against {random} for white noise; that part is taken into the parameters "
                         "and never shows in the residuals.",
}

ZH = {
    "title": "张氏标定法,逐步讲解:{source}",
    "input": "{n_views} 个视图,{n_points} 个点,图像 {width} x {height} 像素;模型:{model}",
    "truth_known": "真值已知(数据集):每一步都与真值并列,并给出误差。",
    "view_chosen": "单应矩阵与 V 的两行取自视图 {view}。",
    "col_value": "数值",
    "col_truth": "真值",
    "col_error": "误差",
    "col_stddev": "标准差",
    "col_view": "视图",
    "fixed": "(固定)",
    "converged": "已收敛",
    "not_converged": "未收敛",
    "seed_typo": "关于种子文档的说明:其 (0.10) 的第一个分式应为 h_1^T P^W / h_3^T P^W"
                 "(两个坐标都除以 H 的第三行)。",
    "s1_title": "1. 单应矩阵(每个视图一个)",
    "s1_cite": "张正友:式 (2),s m = H M,H = K [r1 r2 t];附录 A。种子文档:(0.8)-(0.12)。",
    "s1_text": "每个视图中,标定板平面到图像的映射是一个单应矩阵 H。先把两组点平移到各自的质心,并缩放到平均距离 "
               "sqrt(2)(Hartley 归一化,T_board 与 T_image);再由 2N x 9 的方程组 L x = 0 取最小奇异值对应的奇异向量"
               "作为归一化的 H,然后用一步高斯-牛顿法减小几何误差。",
    "s1_norm": "视图 {view} 的归一化变换:",
    "s1_sv": "视图 {view} 的归一化矩阵 L 的奇异值(最后一个是解处的 |L x|;倒数第二个必须明显大于它):",
    "s1_H": "视图 {view} 的 H(缩放到 H33 = 1):",
    "s1_H_truth": "真值的 K [r1 r2 t](缩放到 H33 = 1):",
    "s1_rms": "视图 {view} 的 H 的重投影误差:DLT 之后 {rms_dlt} 像素,优化之后 {rms} 像素。",
    "s1_H_err": "H 相对真值 K [r1 r2 t] 的相对误差:{err}(镜头畸变使图像弯曲,单应矩阵无法完全拟合)。",
    "s1_all": "各视图 H 的重投影均方根误差(像素):",
    "s2_title": "2. 闭式解:由单应矩阵求 B = K^-T K^-1",
    "s2_cite": "张正友:式 (3)-(4)(h1^T B h2 = 0,h1^T B h1 = h2^T B h2),(6) b,(7) v_ij,(8)-(9) V b = 0,"
               "附录 B。种子文档:(0.15)-(0.20)。",
    "s2_text": "r1 与 r2 单位正交,因此每个 H 给出对称矩阵 B 的六个元素 b = [B11, B12, B22, B13, B23, B33] 的两个线性方程。"
               "先用 N(把图像以中心为原点缩放到约单位大小)左乘各单应矩阵,使 B 的各元素数量级相近;"
               "b 是 V 的最小奇异值对应的奇异向量。",
    "s2_N": "条件化变换 N:",
    "s2_rows": "视图 {view} 的两行(N H 缩放到单位范数):",
    "s2_V": "V({rows} x 6),先是所有视图的 v_12 行,再是 v_11 - v_22 行:",
    "s2_sv": "V 的奇异值:",
    "s2_unknowns": "该模型的未知量:{unknowns}。V 限制在这些未知量上的奇异值:",
    "s2_cond": "条件数 sigma_1 / sigma_(m-1) = {cond}(最小奇异值 {smallest} 是 V b = 0 的残差;它前面的那个奇异值说明 b "
               "被确定得有多好)。",
    "s2_b": "b(单位范数,符号取使 B11 > 0):",
    "s2_B": "B:",
    "s2_appB": "附录 B(作用于条件化后的 B,得到的是 N K 的内参):",
    "s2_back": "回到像素单位,K = N^-1 (N K)(闭式解的内参矩阵):",
    "s2_rms": "用闭式解的 K、第 3 步的位姿且不计畸变时的重投影均方根误差:{rms} 像素。",
    "s2_proj": "闭式解相对真值的投影误差场:均方根 {proj} 像素。",
    "s2_refused": "闭式解拒绝了这些视图:",
    "s2_fallback": "完整的闭式解在这里无解({why})。张正友的论文允许减少未知数(第 3.1 节):主点取图像中心、"
                   "无倾斜时,B 为 diag(1/fx^2, 1/fy^2, 1),每个视图的同样两个方程用线性最小二乘给出 fx 和 fy,"
                   "这正是 OpenCV 的 initIntrinsicParams2D 的初值。它只是初值:第 5 步会优化所有参数,包括主点。",
    "s2_back_constrained": "约束闭式解的内参(优化的初值):",
    "s3_title": "3. 由 K^-1 H 求位姿",
    "s3_cite": "张正友:第 3.1 节(r1 = lambda K^-1 h1,r2 = lambda K^-1 h2,r3 = r1 x r2,t = lambda K^-1 h3,"
               "lambda = 1 / |K^-1 h1|)与附录 C(最近的旋转矩阵)。种子文档:(0.21)。",
    "s3_text": "有噪声时 Q = [r1 r2 r3] 不是旋转矩阵。附录 C 用 Frobenius 范数下最近的旋转矩阵代替它:由奇异值分解 "
               "Q = U S W^T 得 R = U W^T。正交误差在此之前是 |Q^T Q - I|,之后是 |R^T R - I|。",
    "s3_Q": "视图 {view} 取最近旋转之前的 Q 与之后的 R:",
    "s3_table": "各视图:正交误差(之前、之后),旋转向量(弧度),平移:",
    "s3_truth": "各视图与真值相比:旋转误差(度),平移误差(标定板单位):",
    "s4_title": "4. 径向畸变系数的线性估计",
    "s4_cite": "张正友:第 3.3 节,式 (11)-(13)(D k = d,最小二乘求解)。种子文档:(0.3)。",
    "s4_text": "利用第 2-3 步得到的理想(无畸变)像素,每个观测点给出关于 k1、k2 的两个线性方程;其余畸变系数从 0 开始。",
    "s4_rms": "径向线性估计之后的重投影均方根误差:{rms} 像素。",
    "s4_proj": "径向线性估计之后的投影误差场:均方根 {proj} 像素。",
    "s4_lens": "镜头模型 {lens},系数 {coeffs}:线性估计给出 {estimated};{zero} 从 0 开始"
               "(它们为 0 时模型就是张正友的两项径向模型),由第 5 步求得。",
    "fe_title": "1-4. 鱼眼镜头的初值:等距模型初始化",
    "fe_title_refused": "3-4. 闭式解拒绝了该镜头的原始角点:改用等距模型初值",
    "fe_text_refused": ("张正友的闭式解在原始角点上得到的 B 不正定(广角镜头把角点弯得离每视图一个单应矩阵太远),"
                        "所以流程改从等距模型 r = f theta 出发,{lens} 的系数从 0 开始。"),
    "fe_text": ("张正友的闭式解假设针孔相机,不适用于鱼眼镜头的原始角点(远离光轴的标定板成像比针孔模型近得多)。"
                "流程改从等距模型 r = f theta 出发,它是最接近一切实际鱼眼镜头的模型。"),
    "fe_method": "所用初始化:{method}。其焦距 f = {f} 像素;初值:",
    "s5_title": "5. 最大似然估计:列文伯格-马夸尔特法",
    "s5_cite": "张正友:式 (10),加上第 3.3 节的畸变(完整的最大似然估计)。种子文档:(0.22)。",
    "s5_text": "通过最小化重投影误差的平方和,同时优化全部内参与全部位姿;每一步用舒尔补消去位姿。",
    "s5_cost": "每次迭代的代价 F(残差平方和,像素^2):",
    "s5_stop": "{iterations} 次迭代,{status};优化器的说明:{message}",
    "s5_final": "最终数值及其标准差:",
    "s5_rms": "重投影误差(均方根):{rms} 像素。",
    "s5_warp": "使用 --board-warp 时不再假定标定板是平的:mrcal 的弯曲模型 z = x_m (1 - u^2) + y_m (1 - v^2)"
               "(u, v 在角点网格上取 [-1, 1])为雅可比矩阵增加两列,像内参一样为所有视图共享。"
               "拟合结果:x_m = {x} +- {sx} 毫米,y_m = {y} +- {sy} 毫米。",
    "s5_twin": "是什么限制了这个均方根?zhangbench twin IMAGES/ --board COLSxROWS:SQUARE_M 渲染这次标定的数字孪生"
               "(同样的相机和位姿,以及从你的图像中测得的黑白电平、噪声、模糊、光照衰减和 JPEG 质量),"
               "并把均方根分成这些因素能解释的部分和解释不了的部分。",
    "s5_true": "相对真实(无噪声)角点的均方根:{rms_true} 像素;投影误差场:均方根 {proj} 像素,最大 {pmax} 像素。",
    "s5_refused": "优化拒绝了:",
    "reason": "原因:{reason}",
    "detail": "详情(标定程序的原话):{message}",
    "reason_too_few_points": "点或残差太少,不足以确定自由参数",
    "reason_too_few_views": "视图数少于该模型闭式解所需",
    "reason_degenerate_views": "这些视图不能约束内参(标定板相互平行,或处于临界构型)",
    "reason_collinear_points": "某个视图的点共线",
    "reason_not_finite": "坐标为 NaN 或无穷大",
    "reason_mismatched_lengths": "需要一一对应的列表或点数组长度不一致",
    "reason_non_planar": "物体点不在 z = 0 平面上",
    "reason_bad_shape": "数组形状错误",
    "reason_bad_option": "选项无效",
    "reason_not_positive_definite": "B = K^-T K^-1 不是正定矩阵:没有相机能拟合这些单应矩阵",
    "lesson_plots": "图",
    "plot_residuals": "各步之后的残差向量(观测减投影,已放大)",
    "plot_field": "各步之后的投影误差场(真实光线经估计模型投影,减去真值)",
    "plot_cost": "列文伯格-马夸尔特法每次迭代的代价",
    "plot_stage_closed_form": "闭式解",
    "plot_stage_distortion_init": "径向线性估计之后",
    "plot_stage_refined": "列文伯格-马夸尔特之后",
    "plot_iteration": "迭代",
    "plot_cost_axis": "代价 F,像素^2",
    "plot_scale": "箭头放大 x{scale}",
    "plot_no_cjk_font": "zhangbench explain:提示:未安装能显示中文的字体,图中标注改用英文"
                        "(Debian 上:apt-get install fonts-noto-cjk,或以 root 运行 bash .ci/setup)",
    "deg_list": "退化情形(zhangbench explain --degenerate CASE):",
    "deg_title": "退化情形:{case}",
    "deg_setup": "设置:{views} 个视图;模型:{model}。",
    "deg_results": "各标定程序在这些观测上的表现:",
    "deg_refused": "拒绝:{message}",
    "deg_unavailable": "此处不可用:{reason}",
    "deg_ok": "fx {fx},fy {fy},cx {cx},cy {cy};报告的均方根 {rms} 像素;相对真实角点的均方根 {rms_true} 像素;"
              "投影误差场均方根 {proj} 像素(边缘 {edge} 像素)",
    "deg_nearly": "同样的设置,但标定板几乎平行({low}-{high} 度,越过了拒绝的阈值):闭式解会返回,其他程序也一样,"
                  "但焦距有偏差:",
    "deg_why": "原因(用 V 与 J^T J 说明):",
    "deg_V": "V({rows} x {cols},列已归一化):秩 {rank},闭式解需要 {needed}(b 是唯一的零空间向量);最小的奇异值 {sv}。",
    "deg_V_dir": "与真实 b 正交的方向中 V 最弱的方向(秩不足时即第二个零空间向量):{direction},奇异值 {sv}。",
    "deg_J": "真值处的 J^T J({cols} 个参数,列已归一化):秩 {rank} / {cols};最小的奇异值 {sv}。",
    "deg_J_dir": "J^T J 最弱的方向(内参部分,由大到小):{direction}(该方向有 {share} 落在内参上)。",
    "deg_J_second": "次弱的内参方向:{direction}。",
    "deg_J_edge": "单位信息下,图像边缘处的投影最依赖的方向:{direction}。",
    "deg_J_null": "内参零空间的维数(已消去位姿):{dim}。",
    "deg_bias": "系统偏差中被参数吸收的比例(落在 J 的列空间中的部分):{share};被吸收的部分永远不会出现在残差里。",
    "deg_verdict": "最难确定的内参(上面的零空间非空时即不可观):{names}。",
    "deg_verdict_edge": "边缘处的投影最不确定的方向:{names}。",
    "deg_bias_dir": "吸收它的内参(已归一化,由大到小):{direction}。",
    "deg_sweep_row": "噪声 {sigma} 像素,偏差 {bias} 像素:报告的均方根 {rms} 像素,投影误差均方根 {proj} 像素,fx 误差 {fx_err} 像素",
    "case_one_view": "只有一个视图:关于 B 只有两个方程,远远不够。",
    "case_two_views_skew": "两个视图且估计倾斜参数:K 的五个未知量只有四个方程。",
    "case_fronto_parallel": "标定板几乎平行于图像:闭式解的 B 不正定或 V 秩亏;OpenCV 仍可能不加提示地给出偏差达百分之几的焦距。",
    "case_one_axis": "所有标定板都绕同一根轴(图像的竖直轴)倾斜同样的角度:fx 与 fy 互相替代,两个焦距只能确定一个组合。",
    "case_centre_only": "标定板只在图像中心附近:畸变被外推到边缘,那里的投影误差变大,而报告的均方根仍很小。",
    "case_far_small": "一块又远又小的标定板:主点与焦距、位姿互相替代。",
    "case_smooth_bias": "平滑的系统偏差(理想角点,偏差为模型):每块标定板的角点都被拉向其中心,方格尺寸有误或有偏的检测器"
                        "就会这样。白噪声使误差与报告的均方根一起增大;而这种偏差使误差增大,报告的均方根却几乎不变,"
                        "因为参数吸收了它。",
    "case_noise_growing": "噪声与模糊逐渐增大,真实渲染(640 x 480,镜头对焦在远处,光圈逐步开大,角点由 SB 检测器给出):"
                          "检测器的误差随模糊增大,其中很大一部分在每块标定板上是平滑的,于是被位姿与内参吸收,永远不会"
                          "出现在残差里。报告的均方根仍在亚像素级,只增大零点几像素;以像素计,投影误差的增长是它的数倍"
                          "(某些位姿抽样下增大数个像素),fx 也随之偏移,从百分之零点几到超过百分之一。按比例两者在这里"
                          "增长的倍数相近:均方根掩盖的是误差比它大许多倍,且以像素计增长得多许多倍。重投影均方根并不是精度。",
    "deg_blur_row": "光圈 {aperture} 毫米(模糊半径约 {blur} 像素),检测到 {views} / {rendered} 个视图:检测误差 {det} 像素;"
                    "报告的均方根 {rms} 像素,投影误差均方根 {proj} 像素,fx 误差 {fx_err} %;检测误差落在 J 的列空间中的"
                    "比例 {absorbed}(白噪声:{random})",
    "deg_blur_summary": "从最清晰的一组到最模糊的一组:报告的均方根 x{rms_ratio}(增加 {rms_delta} 像素),"
                        "投影误差均方根 x{proj_ratio}(增加 {proj_delta} 像素)。",
    "deg_blur_absorbed": "检测误差(检测角点减真实角点,最模糊的一组)落在 J 的列空间中的比例:{share},白噪声为 {random};"
                         "这部分被参数吸收,永远不会出现在残差里。",
}

CATALOGUE = {"en": EN, "zh": ZH}


def placeholders(text: str) -> set[str]:
    """The ``{names}`` a message expects."""
    return {f for _, f, _, _ in string.Formatter().parse(text) if f}


def message(lang: str, key: str, **values) -> str:
    """The message ``key`` in ``lang``, with ``values`` filled in.

    Raises
    ------
    KeyError
        An unknown language or message id (a programming error: the catalogue test guards it).
    """
    return CATALOGUE[lang][key].format(**values)


class Messages:
    """``T = Messages("zh"); T("s1_title")``: the catalogue of one language."""

    def __init__(self, lang: str) -> None:
        if lang not in CATALOGUE:
            raise KeyError(f"unknown language {lang!r}; known: {', '.join(LANGUAGES)}")
        self.lang = lang

    def __call__(self, key: str, **values) -> str:
        return message(self.lang, key, **values)
