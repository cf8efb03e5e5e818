// Layout facts of the report at the frame's width, posted to the parent page (tests only).
(function(){
function check(){
 var out={viewport:document.documentElement.clientWidth,page:document.documentElement.scrollWidth,tables:[],titles:[],svgs:[]};
 document.querySelectorAll('table').forEach(function(t){
  var w=t.parentNode,cs=getComputedStyle(w),hidden=0,cols=t.querySelectorAll('thead th');
  cols.forEach(function(th){var s=getComputedStyle(th);
   if(th.offsetWidth<=0||s.display==='none'||s.visibility==='hidden'||th.offsetLeft+th.offsetWidth>w.scrollWidth+1)hidden++;});
  var scrolls=(cs.overflowX==='auto'||cs.overflowX==='scroll');
  out.tables.push({id:t.id,columns:cols.length,hidden:hidden,fits:t.offsetWidth<=w.clientWidth+1,scrolls:scrolls,
   wrapRight:w.getBoundingClientRect().right});});
 document.querySelectorAll('figure.chart h3').forEach(function(h){var r=h.getBoundingClientRect();
  out.titles.push({text:h.textContent,cut:h.scrollWidth>h.clientWidth+1,left:r.left,right:r.right});});
 document.querySelectorAll('.main-svg').forEach(function(s){var r=s.getBoundingClientRect();out.svgs.push(r.right);});
 parent.postMessage(JSON.stringify(out),'*');}
function wait(){if(document.body.hasAttribute('data-charts'))setTimeout(check,300);else setTimeout(wait,100);}
wait();})();
